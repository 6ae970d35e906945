"""Every reader of a text input (labels, detections, calibration, oxts, seqmap, model files)
turns a file it cannot read into a DataError naming the file: other encodings, binary data,
and real files mutated at random."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.synthetic import LABEL
from tracker.calib import kitti_reference_calib, write_calib
from tracker.errors import DataError
from tracker.kitti import (
    load_detections,
    load_seqmap,
    load_tracking_file,
    write_results,
    write_seqmap,
)
from tracker.model_io import default_model_path, load_model
from tracker.oxts import load_oxts


def encodings(text: str) -> dict[str, bytes]:
    return {"UTF-16": text.encode("utf-16"), "latin-1": ("é" + text).encode("latin-1"),
            "binary": bytes(range(256)) * 4}


@pytest.mark.parametrize("encoding", ["UTF-16", "latin-1", "binary"])
def test_non_utf8_input_names_the_file_for_every_reader(tmp_path, encoding):
    calib = tmp_path / "calib.txt"
    write_calib(calib, kitti_reference_calib())
    oxts = tmp_path / "oxts.txt"
    oxts.write_text(" ".join(["49.0", "8.4", "110"] + ["0"] * 27) + "\n")
    seqmap = tmp_path / "seqmap.txt"
    seqmap.write_text("0000 empty 000000 000010\n")
    readers = {"labels.txt": (load_tracking_file, LABEL + "\n"),
               "dets.txt": (load_detections, LABEL + " 0.5\n"),
               "calib.txt": (lambda p: __import__("tracker.calib").calib.load_calib(p),
                             calib.read_text()),
               "oxts.txt": (load_oxts, oxts.read_text()),
               "seqmap.txt": (load_seqmap, seqmap.read_text()),
               "model.json": (load_model, default_model_path("Car", learned=False).read_text())}
    for name, (reader, text) in readers.items():
        path = tmp_path / name
        path.write_bytes(encodings(text)[encoding])
        with pytest.raises(DataError, match=f"{path}") as info:
            reader(path)
        assert any(word in str(info.value) for word in ("UTF", "binary", "not a")), info.value


def fuzz_sources(kitti_root_or_none: Path | None, tmp: Path) -> dict[str, tuple]:
    """Reader -> (a reader, a real file's first lines), for the sample and the KITTI split."""
    from tracker.calib import load_calib
    from workbench.sim.sample_data import default_root, is_complete

    sources: dict[str, tuple] = {}
    sample = default_root()
    if is_complete(sample):
        t = sample / "training"
        sources.update({
            "sample labels": (load_tracking_file, t / "label_02" / "0000.txt"),
            "sample oxts": (load_oxts, t / "oxts" / "0000.txt"),
            "sample calib": (load_calib, t / "calib" / "0000.txt"),
            "sample pointrcnn": (load_detections, sample / "detections/sim/Car/0000.txt"),
            "sample object format": (load_detections,
                                     sample / "detections/sim_kitti/Car/0000.txt"),
        })
    if kitti_root_or_none is not None:
        t = kitti_root_or_none / "training"
        sources.update({
            "kitti labels": (load_tracking_file, t / "label_02" / "0011.txt"),
            "kitti calib": (load_calib, t / "calib" / "0011.txt"),
            "kitti pointrcnn": (load_detections,
                                kitti_root_or_none / "detections/pointrcnn/Car/0011.txt"),
        })
        results = tmp / "results.txt"
        labels = load_tracking_file(t / "label_02" / "0011.txt")
        write_results(results, labels[labels.track_id >= 0][:60])
        sources["results"] = (load_tracking_file, results)
    seqmap = tmp / "seqmap.txt"
    write_seqmap(seqmap, {"0000": 154, "0002": 233, "0011": 373})
    sources["seqmap"] = (load_seqmap, seqmap)
    sources["model"] = (load_model, default_model_path("Car"))
    return sources


MUTATIONS = st.lists(st.tuples(st.sampled_from(["flip", "truncate", "duplicate", "delete",
                                                "swap", "insert"]),
                               st.integers(0, 2**31), st.integers(0, 255)),
                     min_size=1, max_size=4)


def mutate(data: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    for op, where, byte in ops:
        lines = data.split(b"\n")
        if op == "flip" and data:
            i = where % len(data)
            data = data[:i] + bytes([data[i] ^ (1 + byte % 255)]) + data[i + 1:]
        elif op == "truncate":
            data = data[:where % (len(data) + 1)]
        elif op == "insert":
            i = where % (len(data) + 1)
            data = data[:i] + bytes([byte]) + data[i:]
        elif op == "duplicate" and lines:
            i = where % len(lines)
            data = b"\n".join(lines[:i + 1] + lines[i:])
        elif op == "delete" and lines:
            i = where % len(lines)
            data = b"\n".join(lines[:i] + lines[i + 1:])
        elif op == "swap" and lines:
            i = where % len(lines)
            sep = b"," if b"," in lines[i] else b" "
            fields = lines[i].split(sep)
            if len(fields) > 1:
                a, b = where % len(fields), byte % len(fields)
                fields[a], fields[b] = fields[b], fields[a]
                lines[i] = sep.join(fields)
            data = b"\n".join(lines)
    return data


@pytest.fixture(scope="module")
def fuzz_inputs(tmp_path_factory, request) -> dict[str, tuple]:
    from tests.conftest import SHARED_KITTI

    tmp = tmp_path_factory.mktemp("fuzz")
    kitti = SHARED_KITTI if (SHARED_KITTI / "training" / "label_02").is_dir() else None
    inputs = {}
    for name, (reader, path) in fuzz_sources(kitti, tmp).items():
        head = b"\n".join(path.read_bytes().split(b"\n")[:40]) + b"\n"
        inputs[name] = (reader, head)
    return inputs


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(which=st.integers(0, 100), ops=MUTATIONS)
def test_mutated_real_files_parse_or_raise_a_data_error_naming_the_file(fuzz_inputs, tmp_path,
                                                                        which, ops):
    names = sorted(fuzz_inputs)
    name = names[which % len(names)]
    reader, original = fuzz_inputs[name]
    path = tmp_path / f"fuzzed-{name.replace(' ', '_')}.txt"
    path.write_bytes(mutate(original, ops))
    try:
        reader(path)
    except DataError as exc:
        assert str(path) in str(exc), (name, str(exc))
