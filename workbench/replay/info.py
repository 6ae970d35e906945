"""What a recording says about its run: the summary panel's text and the ``info`` values
(which model ran and why, its file and hash, the domain check; the package versions)."""

from __future__ import annotations

import importlib.metadata
import json

from workbench.analysis.run import RunData
from workbench.replay.error_layer import ErrorLayer


def summary_markdown(data: RunData, errors: ErrorLayer | None) -> str:
    """The headline metrics and what the errors come from (the first panel), then which model
    ran and whether the detections fit it."""
    if errors is None:
        text = "\n".join([f"# {data.sequence.name} · {data.cls}", "",
                          "No labels of this class: no metrics."])
    else:
        text = errors.summary_markdown()
    return "\n".join([text, "", *model_lines(data)])


def model_lines(data: RunData) -> list[str]:
    """Markdown lines: the model and why, its file and hash, the domain check."""
    record = data.model_record()
    lines = [f"* {record['model_choice']}"] if record["model_choice"] else []
    if record["model_path"] is not None:
        lines.append(f"* model file `{record['model_path']}` (SHA-256 "
                     f"`{record['model_sha256']}`)")
    check = record["domain_check"]
    if check is not None:
        lines.append(f"* **{check['warning']}**" if check["warning"] else
                     f"* the detections fit the model: {data.domain.statistics()}")
    return lines


def model_values(data: RunData) -> dict[str, str]:
    """The recording's ``info`` values of what made it (:meth:`RunData.model_record`;
    structured values as JSON) and the domain check's warning (empty when it fits)."""
    record = data.model_record()
    if record["domain_check"] is not None:
        record["domain_warning"] = record["domain_check"]["warning"] or ""
    return {k: v if isinstance(v, str) else json.dumps(v, sort_keys=True)
            for k, v in record.items() if v is not None}


def package_version(package: str) -> str:
    """An installed package's version, or ``"not installed"``."""
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"
