"""Two evaluation runs paired per view (eval/compare.py, ``physgen compare``)."""

import json
import math

import pytest

from physgen_ros.cli.main import main
from physgen_ros.eval.compare import paired, table


def _rec(sample, method, cd, iou, bin_name="B1", valid=True, noise=None, seed=42):
    return {"sample": sample, "seed": seed, "method": method, "bin": bin_name, "noise": noise,
            "valid": valid, "metrics": {"cd": cd, "voxel_iou": iou} if valid else {}}


def test_paired_means_differences_and_verdicts():
    a = [_rec(i, "ours", 0.03 + 0.01 * i, 0.10, "B1" if i < 3 else "B2") for i in range(6)]
    # B: CD lower by 0.002 ± a little on every view, IoU equal but for one view
    b = [_rec(i, "baseline", 0.028 + 0.01 * i + 0.0002 * (-1) ** i, 0.10 + 0.05 * (i == 4),
              "B1" if i < 3 else "B2") for i in range(6)]
    b.append(_rec(0, "baseline", 9.0, 9.0, noise="mask_2px"))  # noisy rows are not paired
    a.append(_rec(6, "ours", 0.1, 0.1, "B2", valid=False))  # no pair: A invalid there
    b.append(_rec(6, "baseline", 0.1, 0.1, "B2"))
    res = paired(a, "ours", b, "baseline")
    assert set(res) == {"B1", "B2", "All"}
    allv = res["All"]
    assert (allv["views"], allv["pairs"], allv["valid_a"], allv["valid_b"]) == (7, 6, 6, 7)
    d = [-0.002 + 0.0002 * (-1) ** i for i in range(6)]
    mean_d = sum(d) / 6
    se = math.sqrt(sum((x - mean_d) ** 2 for x in d) / 5 / 6)
    cd = allv["cd"]
    assert cd["diff"] == pytest.approx(mean_d) and cd["se"] == pytest.approx(se)
    assert cd["b_wins"] == 6 and cd["verdict"] == 1  # lower CD: B better, beyond the noise
    assert cd["a"] - cd["b"] == pytest.approx(-mean_d)
    iou = allv["voxel_iou"]
    assert iou["diff"] == pytest.approx(0.05 / 6) and iou["b_wins"] == 1
    assert iou["verdict"] == 0  # one view of six: within the per-view noise
    assert res["B1"]["pairs"] == 3 and res["B2"]["pairs"] == 3
    text = table(res, "A", "B", metrics=("cd", "voxel_iou"))
    assert "| All | 6/7 |" in text and "6/6)*" in text


def test_runs_without_shared_views_or_method_are_refused():
    with pytest.raises(ValueError, match="share no"):
        paired([_rec(0, "ours", 1, 1)], "ours", [_rec(1, "ours", 1, 1)], "ours")
    with pytest.raises(ValueError, match="no clean records of method 'baseline'"):
        paired([_rec(0, "ours", 1, 1)], "ours", [_rec(0, "ours", 1, 1)], "baseline")


def test_compare_command(tmp_path, capsys):
    for name, cd in (("a", 0.03), ("b", 0.02)):
        (tmp_path / name).mkdir()
        recs = [_rec(i, "ours", cd + 0.001 * i, 0.2) for i in range(4)]
        recs += [_rec(i, "baseline", 0.05, 0.3) for i in range(4)]
        (tmp_path / name / "records.json").write_text(json.dumps(recs))
    out = tmp_path / "cmp.json"
    assert main(["compare", str(tmp_path / "a"), f"{tmp_path / 'b'}:baseline",
                 "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["b"].endswith("b:baseline")
    assert res["bins"]["All"]["cd"]["diff"] == pytest.approx(0.05 - (0.03 + 0.0015))
    assert "paired per view" in capsys.readouterr().out
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "missing")]) == 2
    assert "not an evaluation folder" in capsys.readouterr().err
