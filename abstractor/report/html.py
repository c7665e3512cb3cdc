"""The run report: one HTML page with the tables and figures of every stage, plus PNG/CSV/JSON."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def learning_curve(log_dir: Path, out: Path) -> Path | None:
    """Mean PPO episode reward per iteration, read from the learner's TensorBoard events."""
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    except ImportError:
        return None
    accumulator = EventAccumulator(str(log_dir))
    accumulator.Reload()
    tags = [t for t in accumulator.Tags().get("scalars", []) if "reward" in t.lower() and "mean" in t.lower()]
    if not tags:
        return None
    events = accumulator.Scalars(tags[0])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([e.step for e in events], [e.value for e in events])
    ax.set_xlabel("PPO iteration")
    ax.set_ylabel(tags[0])
    ax.set_title("policy learning in the frozen NRD")
    fig.tight_layout()
    path = out / "ppo_curve.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def table_html(rows: list[dict[str, Any]], columns: list[str]) -> str:
    """An HTML table of `rows` (dicts) over `columns`."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(row.get(c, '')))}</td>" for c in columns) + "</tr>"
        for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def write_report(out: Path, title: str, sections: list[tuple[str, str, list[Path]]]) -> Path:
    """An HTML page of (heading, html body, images) sections; images are referenced relative to `out`."""
    parts = [f"<h1>{html.escape(title)}</h1>"]
    for heading, body, images in sections:
        parts.append(f"<h2>{html.escape(heading)}</h2>{body}")
        for image in images:
            rel = (
                Path(image).resolve().relative_to(out.resolve())
                if Path(image).resolve().is_relative_to(out.resolve())
                else image
            )
            parts.append(f'<p><img src="{html.escape(str(rel))}" style="max-width:100%"></p>')
    style = ("body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;margin:1em 0}"
             "td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}th{background:#eee}")  # fmt: skip
    page = f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title><style>{style}</style></head><body>{''.join(parts)}</body></html>"
    path = out / "report.html"
    path.write_text(page)
    return path
