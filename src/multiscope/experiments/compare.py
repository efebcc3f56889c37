"""Two reproductions side by side: the paper's number, the paper's method as reimplemented here, and ours.

``multiscope reproduce`` writes one report per method. :func:`side_by_side` reads two of its
``summary.json`` files (ours, and the same experiment under ``--method paper``), checks that
they are the same experiment, protocol, world, seeds and rows, and gives one Markdown table
whose every cell reads *paper / the paper's method here / ours*, with each method's tail
(p95 of the tool's error, trials confidently wrong) beside it.

Errors are one line naming the file and what disagrees (:class:`~multiscope.errors.RecordError`).
"""

from __future__ import annotations

from pathlib import Path

from multiscope import files
from multiscope.errors import RecordError

#: What the two reproductions must share to be compared cell by cell.
SHARED = ("experiment", "protocol", "seeds")


def load_summary(path) -> dict:
    """A reproduction's ``summary.json`` (a folder or the file itself), its format checked."""
    path = Path(path)
    path = path / "summary.json" if path.is_dir() else path
    if not path.is_file():
        raise RecordError(f"{path}: no such file (give a `multiscope reproduce` folder or its summary.json)")
    data = files.read_json(path, "reproduction summary", RecordError)
    if not isinstance(data, dict) or data.get("format") != "multiscope.reproduction" or not isinstance(
            data.get("rows"), list):
        raise RecordError(f"{path}: format: expected a multiscope.reproduction summary (from `multiscope reproduce`)")
    for row in data["rows"]:
        if not isinstance(row, dict) or not isinstance(row.get("ours"), dict) or "row" not in row:
            raise RecordError(f"{path}: rows: expected rows with 'row' and 'ours', got {str(row)[:60]!r}")
    return {**data, "_path": str(path)}


def _get(summary: dict, key: str):
    if key != "world" or "world" in summary:
        return summary.get(key)
    words = str(summary.get("command") or "").split()
    return words[words.index("--world") + 1] if "--world" in words[:-1] else "ideal"


def _pm(stats: dict | None, signed: bool = False) -> str:
    if not stats or stats.get("mean") is None:
        return "—"
    return f"{stats['mean']:+.2f} ± {stats['std']:.2f}" if signed else f"{stats['mean']:.2f} ± {stats['std']:.2f}"


def _paper(pair, signed: bool = False) -> str:
    if not pair:
        return "—"
    return f"{pair[0]:+.2f} ± {pair[1]:.2f}" if signed else f"{pair[0]:.2f} ± {pair[1]:.2f}"


def _task(task) -> str:
    return "—" if not task else f"{task['percent']:.0f} %"


def _tail(ours: dict) -> str:
    tail = ours.get("tail") or {}
    p95 = (tail.get("tool") or {}).get("trans_cm", {}).get("p95")
    wrong = (tail.get("confidently_wrong") or {}).get("count")
    return "—" if p95 is None else f"{p95:.2f} cm, {wrong}"


def side_by_side(ours_path, method_path) -> str:
    """The Markdown report of two reproductions (see the module docstring).

    Raises:
        RecordError: a file that is no summary, or two that differ in experiment, protocol, world, seeds or rows.
    """
    ours, method = load_summary(ours_path), load_summary(method_path)
    for key in SHARED + ("world",):
        # A summary written before it named its world ran in the ideal one unless its command says otherwise.
        if _get(ours, key) != _get(method, key):
            raise RecordError(f"{method['_path']}: {key} {method.get(key)!r} is not {ours['_path']}'s "
                              f"{ours.get(key)!r}: only the same trials can be compared cell by cell")
    rows_a, rows_b = [r["row"] for r in ours["rows"]], [r["row"] for r in method["rows"]]
    if rows_a != rows_b:
        raise RecordError(f"{method['_path']}: rows {rows_b} are not {ours['_path']}'s {rows_a}")
    seeds = ours["seeds"]
    lines = [f"# {ours['experiment']}: the paper, the paper's method here, ours — protocol `{ours['protocol']}`", "",
             f"- **Seeds** {seeds[0]}–{seeds[-1]} ({len(seeds)} trials a row), the same for both methods; "
             f"world `{_get(ours, 'world')}`.",
             f"- **Ours**: {ours.get('config_source', 'the defaults')}, commit `{ours.get('commit')}` "
             f"({ours['_path']}).",
             f"- **The paper's method**: {method.get('config_source', 'the defaults')}, commit `{method.get('commit')}` "
             f"({method['_path']}).", "",
             "Each cell: the paper's / the paper's method here / ours, mean ± stdev over the trials (translation "
             "in cm, signed rotation in degrees); the tail: p95 of the tool's translation error and the trials "
             "confidently wrong (off 0.5 cm or 3° with the truth outside the last 90 % region), the paper's "
             "method / ours.", "",
             "| row | tool trans (cm) | tool rot (deg) | probe trans (cm) | probe rot (deg) | task | tail |",
             "|---|---|---|---|---|---|---|"]
    for a, b in zip(ours["rows"], method["rows"]):
        paper = a.get("paper") or {}
        cells = [f"`{a['row']}`"]
        for key in ("tool_trans", "tool_rot", "probe_trans", "probe_rot"):
            signed = key.endswith("rot")
            cells.append(f"{_paper(paper.get(key), signed)} / {_pm(b['ours'].get(key), signed)} / "
                         f"**{_pm(a['ours'].get(key), signed)}**")
        paper_task = paper.get("task_success")
        cells.append(f"{'—' if paper_task is None else f'{paper_task:.0f} %'} / {_task(b['ours'].get('task_success'))} / "
                     f"**{_task(a['ours'].get('task_success'))}**")
        cells.append(f"{_tail(b['ours'])} / **{_tail(a['ours'])}**")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
