"""``multiscope compare``: two reproductions side by side, the paper / the paper's method here / ours in every cell."""

import json
from pathlib import Path

from multiscope.cli import main

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


def _summaries(tmp_path, edit=None):
    ours = json.loads((RESULTS / "table3-paper" / "summary.json").read_text())
    method = json.loads((RESULTS / "table3-paper-method" / "summary.json").read_text())
    if edit:
        edit(method)
    paths = tmp_path / "ours.json", tmp_path / "method.json"
    paths[0].write_text(json.dumps(ours))
    paths[1].write_text(json.dumps(method))
    return ours, method, paths


def test_every_cell_reads_the_paper_the_papers_method_and_ours(tmp_path, capsys):
    ours, method, (a, b) = _summaries(tmp_path)
    out = tmp_path / "side" / "REPORT.md"
    assert main(["compare", str(a), str(b), "--out", str(out)]) == 0
    text = out.read_text()
    for row_a, row_b in zip(ours["rows"], method["rows"]):
        line = next(l for l in text.splitlines() if l.startswith(f"| `{row_a['row']}` |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        paper = row_a["paper"]["tool_trans"]
        mine, theirs = row_a["ours"]["tool_trans"], row_b["ours"]["tool_trans"]
        assert cells[1] == (f"{paper[0]:.2f} ± {paper[1]:.2f} / {theirs['mean']:.2f} ± {theirs['std']:.2f} / "
                            f"**{mine['mean']:.2f} ± {mine['std']:.2f}**")
        p95 = row_b["ours"]["tail"]["tool"]["trans_cm"]["p95"]
        assert cells[6].startswith(f"{p95:.2f} cm, {row_b['ours']['tail']['confidently_wrong']['count']} / ")
    assert "Seeds** 0–9 (10 trials a row)" in text and "world `ideal`" in text


def test_two_reproductions_of_other_trials_are_refused_in_one_line(tmp_path, capsys):
    _, _, (a, b) = _summaries(tmp_path, edit=lambda m: m.update(seeds=list(range(10, 20))))
    assert main(["compare", str(a), str(b)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "method.json: seeds" in err and "cell by cell" in err, err
    _, _, (a, b) = _summaries(tmp_path, edit=lambda m: m["rows"].pop())
    assert main(["compare", str(a), str(b)]) == 2
    assert "rows [" in capsys.readouterr().err
    b.write_text("{\"format\": \"x\"}")
    assert main(["compare", str(a), str(b)]) == 2
    assert "expected a multiscope.reproduction summary" in capsys.readouterr().err
