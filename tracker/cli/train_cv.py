"""``python -m tracker.train --cv K``: the cross-validation run (:mod:`tracker.learn.cv`), its
fold models, ``cv.json`` and the figures it prints (:mod:`tracker.cli.train` parses the
command)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def cross_validate_run(sequences, config, out: Path, k: int, effective: dict, observer) -> int:
    """``--cv K``: train and score the fold models, write them, ``cv.json`` and print the
    figures (:mod:`tracker.learn.cv`); 0."""
    from tracker.costs.learned import save_learned_model
    from tracker.domain import TrainingData
    from tracker.learn.cv import cross_validate
    from tracker.learn.data import default_folds
    from tracker.outputs import write_manifest

    folds = default_folds(sequences, k)
    on_step = observer.on_step if observer is not None else None
    result = cross_validate(sequences, config, folds, log=print, on_step=on_step,
                            keep_models=True)
    picks = result.nested_epochs()
    for i, (fold, epoch) in enumerate(zip(result.folds, picks, strict=True)):
        trained = [s.name for s in sequences if s.name not in fold.held_out]
        notes = {"trained_on": trained, "held_out": fold.held_out, "epoch": epoch + 1,
                 "mode": config.mode, "command": effective["command"], "cv_fold": i + 1}
        training = TrainingData.of_sequences(
            [s for s in sequences if s.name not in fold.held_out], config.tracker.cls)
        save_learned_model(out / f"fold_{i + 1}" / "model.npz", fold.models[epoch],
                           fold.trackers[epoch].to_dict(), notes, training.to_dict())
    report = cv_report(result, folds)
    write_manifest(out, "cv.json", report)
    nested = report["nested"]
    print(f"cross-validated ({len(folds)} folds, epochs chosen on the other folds): MOTA "
          f"{100 * nested['mota']:.2f} % HOTA {100 * nested['hota']:.2f} % IDS {nested['ids']} "
          f"FP {nested['fp']} FN {nested['fn']}; best common epoch {report['best_epoch']}")
    for i, row in enumerate(report["fold_rows"]):
        matching = "" if row["matching_error"] is None else \
            f", matching {100 * row['matching_error']:.2f} %"
        print(f"  fold {i + 1} ({','.join(row['held_out'])}), epoch {row['epoch']}: MOTA "
              f"{100 * row['mota']:.2f} % HOTA {100 * row['hota']:.2f} % IDS {row['ids']}"
              f"{matching}")
    for key, s in report["spread"].items():
        name = {"mota": "MOTA", "hota": "HOTA"}.get(key, key.replace("_", " "))
        print(f"  across folds {name}: {100 * s['mean']:.2f} +- "
              f"{100 * s['sd']:.2f} % (sd), {100 * s['min']:.2f} .. {100 * s['max']:.2f} %")
    for method, row in report["matching"].items():
        best = list(row["thresholds"].values())
        spread = f"; its sequences' best thresholds {min(best):.3g} .. {max(best):.3g}" \
            if best else ""
        print(f"  matching {method:22s} {100 * row['error']:6.2f} %{spread}")
    if not report["matching"]:
        print("  no matching table: fewer than two sequences have candidate pairs (each one's "
              "thresholds are chosen on the others)")
    print(f"wrote {out / 'cv.json'} and {len(folds)} fold models")
    print(f"errors on unseen sequences, e.g. fold 1: python -m workbench.report --data "
          f"{effective['data']} --dets {effective['dets']} --model {out / 'fold_1' / 'model.npz'} "
          f"--seqs {','.join(folds[0])} --out report/fold_1")
    return 0


def cv_report(result, folds) -> dict[str, Any]:
    """The content of ``cv.json``."""
    from tracker.learn.cv import fold_spread

    by_epoch = [result.epoch_summary(e) for e in range(result.n_epochs)]
    table = result.matching()
    matching = {m: {"error": r.error_rate, "positive_error": r.positive_error_rate,
                    "negative_error": r.negative_error_rate, "pairs": r.pairs,
                    "positives": r.positives, "pooled_error": r.pooled_error_rate,
                    "thresholds": r.thresholds}
                for m, r in table.items()}
    rows = result.fold_rows(table.get("match_net"))
    return {"folds": folds, "by_epoch": by_epoch, "best_epoch": result.best_epoch() + 1,
            "nested": result.nested(), "matching": matching, "fold_rows": rows,
            "spread": fold_spread(rows), "seconds": [round(f.seconds, 1) for f in result.folds]}
