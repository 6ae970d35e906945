"""The bundled sample: a simulated KITTI-format world, rendered on first use.

Nothing large is committed: ``sample_data/`` holds a README, and the data itself is generated
by :mod:`workbench.sim.generate` into ``sample_data/rendered/`` (git-ignored) the first time a
tool asks for it (about 0.8 GB, under a minute). A version stamp written last (``.stamp``: a
hash of the generator version and config) marks a complete sample; a missing or different stamp
means regenerate (``python -m workbench.generate --out sample_data/rendered`` with the default
config writes the same stamp, so a sample rendered by hand is used as it is). Generation goes
into a temporary folder beside the target, renamed into place when
complete, so an interrupted run never leaves a half-written sample that looks complete; the
temporary folder of a killed render is removed by the next one (:mod:`tracker.outputs`), and
two first renders at once take a lock (``.rendered.lock`` beside the sample): the second waits
and then uses the first one's sample instead of rendering it again.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tracker.errors import DataError
from tracker.outputs import exclusive_lock, remove_stale_temporaries
from workbench.sim.generate import VERSION_STAMP, GenerateConfig, generate

#: The sample's size and seed (what ``python -m workbench.generate`` makes by default).
SAMPLE_CONFIG = GenerateConfig()
STAMP_NAME = VERSION_STAMP


def default_root() -> Path:
    """``<repository>/sample_data/rendered``."""
    return Path(__file__).resolve().parents[2] / "sample_data" / "rendered"


def is_complete(root: Path, config: GenerateConfig = SAMPLE_CONFIG) -> bool:
    """True when ``root`` holds a finished sample made with ``config`` and this generator."""
    stamp = root / STAMP_NAME
    return stamp.is_file() and stamp.read_text().strip() == config.stamp()


def ensure_sample_data(root: Path | None = None, config: GenerateConfig = SAMPLE_CONFIG,
                       workers: int = 2) -> Path:
    """The rendered sample root (holding ``training/``, ``detections/``), generated if needed.

    Prints to stderr what it does when it has to render. Safe against interruption (temporary
    folder + rename) and against a concurrent call (the first complete sample wins).
    """
    root = Path(root) if root is not None else default_root()
    if is_complete(root, config):
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    lock = root.parent / f".{root.name}.lock"
    with exclusive_lock(lock, f"another process is rendering the sample data at {root}; "
                              f"waiting for it ..."):
        if is_complete(root, config):        # the other process rendered it meanwhile
            return root
        removed = remove_stale_temporaries(root)
        if removed:
            print(f"removed {len(removed)} temporary folder(s) of an interrupted render: "
                  f"{', '.join(p.name for p in removed)}", file=sys.stderr)
        _render(root, config, workers)
    print(f"sample data ready: {root}", file=sys.stderr)
    return root


def _render(root: Path, config: GenerateConfig, workers: int) -> None:
    """Generate into a temporary sibling, then swap it in (the caller holds the lock).

    The writer rule of every command (:mod:`tracker.outputs`) holds here too: the sample
    replaces only a world that ``python -m workbench.generate`` wrote (the sample itself, or one
    rendered by hand into ``sample_data/rendered``), and never one holding anything else: files
    put into the sample folder are not deleted with an out-of-date sample. A sample rendered
    before worlds carried the writer's stamp is known by its version stamp and adopted.
    """
    from tracker.outputs import atomic_folder, check_output_folder, read_stamp, write_stamp
    from workbench.sim.generate import WRITER

    reason = "missing" if not root.exists() else "out of date or incomplete"
    if root.is_dir() and (root / STAMP_NAME).is_file() and read_stamp(root) is None:
        write_stamp(root, WRITER)
    try:
        check_output_folder(root, overwrite=True, writer=WRITER, option="sample data")
    except DataError as exc:
        raise DataError(f"{exc} (the sample is rendered there: move that away, or pass "
                        f"--data)") from None
    print(f"sample data at {root} is {reason}: rendering the simulated KITTI world "
          f"({config.num_sequences} sequences x {config.num_frames} frames, seed "
          f"{config.seed}); this takes about a minute and happens once.", file=sys.stderr)
    with atomic_folder(root, overwrite=True, writer=WRITER, option="sample data") as tmp:
        generate(tmp, config, progress=True, workers=workers)
