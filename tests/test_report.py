"""kdfvote.evaluation.report: per-object accuracy tables (the paper's Occlusion LINEMOD layout)."""

from __future__ import annotations

import json

import pytest

from kdfvote.evaluation.report import LMO_OBJECTS, build_report, to_markdown, write_report

# The KDFNet column of the paper's tab:linemod:results (ADD(-S) %), rebuilt from counts out of 1000
PAPER_ADD_S = {1: 19.5, 5: 78.4, 6: 28.2, 8: 75.1, 9: 38.6, 10: 51.2, 11: 52.1, 12: 59.0}


def _records(acc: dict[int, float], n: int = 1000, key: str = "add_s"):
    out = []
    for obj_id, pct in acc.items():
        k = round(pct * n / 100)
        out += [{"obj_id": obj_id, key: i < k, "proj": i % 2 == 0} for i in range(n)]
    return out


class TestBuildReport:
    def test_smoke(self):
        rep = build_report(
            [
                {"obj_id": 1, "add_s": True, "proj": False},
                {"obj_id": 1, "add_s": False, "proj": True},
                {"obj_id": 10, "add_s": True, "proj": True},
            ]
        )
        assert rep["metrics"] == ["add_s", "proj"]
        assert rep["columns"] == {"add_s": "ADD(-S)", "proj": "2D Projection"}
        ape, eggbox = rep["rows"]
        assert (ape["name"], ape["n"], ape["add_s"], ape["proj"]) == ("ape", 2, 50.0, 50.0)
        assert (eggbox["name"], eggbox["add_s"], eggbox["add_s_correct"]) == ("eggbox", 100.0, 1)
        # the average is over objects (as in the paper), not over predictions
        assert rep["average"]["add_s"] == 75.0 and rep["average"]["n"] == 3

    def test_paper_table(self):
        rep = build_report(_records(PAPER_ADD_S))
        assert [r["name"] for r in rep["rows"]] == list(LMO_OBJECTS.values())
        assert [r["add_s"] for r in rep["rows"]] == pytest.approx(list(PAPER_ADD_S.values()))
        assert rep["average"]["add_s"] == pytest.approx(50.2625)  # the paper rounds to 50.3

    def test_objects_and_names(self):
        recs = [{"name": "glue", "add_s": True}, {"obj_id": 99, "add_s": False}]
        rep = build_report(recs, objects=[1, "glue", 99])
        assert [r["name"] for r in rep["rows"]] == ["ape", "glue", "obj_000099"]
        assert rep["rows"][0]["add_s"] is None and rep["rows"][0]["n"] == 0
        assert rep["rows"][1]["obj_id"] == 11
        # a metric a record lacks does not count for it
        assert rep["rows"][1]["proj"] is None and rep["average"]["proj"] is None
        assert rep["average"]["add_s"] == 50.0

    def test_exception(self):
        with pytest.raises(ValueError, match=r"records\[0\].*obj_id"):
            build_report([{"add_s": True}])
        with pytest.raises(ValueError, match=r"records\[1\]\['add_s'\] must be a bool"):
            build_report([{"obj_id": 1, "add_s": True}, {"obj_id": 1, "add_s": 0.3}])
        with pytest.raises(ValueError, match="metrics"):
            build_report([], metrics=[])
        with pytest.raises(ValueError, match="mapping"):
            build_report([(1, True)])


class TestToMarkdown:
    def test_layout(self):
        md = to_markdown(build_report(_records(PAPER_ADD_S)))
        lines = md.splitlines()
        assert lines[0] == "| object | ADD(-S) | 2D Projection |"
        assert lines[1] == "|:--|--:|--:|"
        assert lines[2] == "| ape | 19.5 | 50.0 |"
        assert lines[9] == "| holepuncher | 59.0 | 50.0 |"
        assert lines[10] == "| average | 50.3 | 50.0 |"
        assert len(lines) == 11 and md.endswith("\n")

    def test_missing_and_title(self):
        rep = build_report([{"obj_id": 5, "add_s": True}], objects=[1, 5], title="LM-O")
        lines = to_markdown(rep, digits=2).splitlines()
        assert lines[0] == "LM-O"
        assert "| ape | – | – |" in lines and "| can | 100.00 | – |" in lines

    def test_exception(self):
        with pytest.raises(ValueError, match="build_report"):
            to_markdown({"rows": []})


class TestWriteReport:
    def test_writes_both(self, tmp_path):
        rep = build_report(_records({1: 10.0, 5: 20.0}, n=10))
        md, js = write_report(rep, tmp_path / "out" / "lmo")
        assert md == tmp_path / "out" / "lmo.md" and js == tmp_path / "out" / "lmo.json"
        assert md.read_text() == to_markdown(rep)
        assert json.loads(js.read_text()) == rep
        assert to_markdown(json.loads(js.read_text())) == to_markdown(rep)
        # no temporary files left behind; a second write replaces the first
        write_report(build_report([{"obj_id": 1, "add_s": True, "proj": True}]), md.with_suffix(""))
        assert sorted(p.name for p in md.parent.iterdir()) == ["lmo.json", "lmo.md"]
        assert json.loads(js.read_text())["rows"][0]["add_s"] == 100.0

    def test_failure_leaves_old_file(self, tmp_path):
        rep = build_report([{"obj_id": 1, "add_s": True}])
        md, js = write_report(rep, tmp_path / "r")
        bad = dict(rep, title=float("nan"))  # JSON refuses NaN
        with pytest.raises(ValueError):
            write_report(bad, tmp_path / "r")
        assert json.loads(js.read_text()) == rep
        assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "r.md"]
