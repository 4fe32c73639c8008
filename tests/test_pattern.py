"""The pattern table (eval/pattern.py): paired cells with known answers, read from a run directory's files."""

from __future__ import annotations

import math

import pytest

from residual_mppi_gym.cli import main as cli
from residual_mppi_gym.eval.harness import RESULT_FIELDS, episode_path, open_run_dir
from residual_mppi_gym.eval.pattern import (
    COMPARISONS,
    NOT_RUN,
    PatternComparison,
    compare,
    pattern_markdown,
    pattern_row,
    verdict,
)
from residual_mppi_gym.utils.io import atomic_write_json


def _episode(out, method, seed, total, addon=0.0, metric=0.0):
    result = {k: 0.0 for k in RESULT_FIELDS} | {"total": total, "addon": addon, "metric": metric}
    record = {"task": "halfcheetah", "method": method, "seed": seed, "result": result}
    atomic_write_json(episode_path(out, method, seed), record, sealed=True)


@pytest.fixture
def run_dir(tmp_path):
    """Prior, Residual, Greedy and Full on seeds 0-3 with hand-set totals; Guided on seeds 0-1 only."""
    open_run_dir(tmp_path, {"task": "halfcheetah", "samples": 10000, "horizon": 2})
    prior = [100.0, 200.0, 300.0, 400.0]
    for seed, p in enumerate(prior):
        _episode(tmp_path, "prior", seed, p, addon=-20.0, metric=0.24)
        # Residual: prior + 10 + seed (diffs 10, 11, 12, 13: mean 11.5, std 1.29, SE 0.645)
        _episode(tmp_path, "residual", seed, p + 10.0 + seed, addon=-10.0 + seed, metric=0.10)
        # Greedy: Residual's totals plus (+3, −3, +4, −4): a level difference
        _episode(tmp_path, "greedy", seed, p + 10.0 + seed + (3.0, -3.0, 4.0, -4.0)[seed])
        _episode(tmp_path, "full", seed, p + 500.0)  # far above Residual: "no"
    for seed in (0, 1):
        _episode(tmp_path, "guided", seed, prior[seed] + 10.0 + seed - 2.0)
    return tmp_path


def test_verdict_is_the_two_se_rule():
    assert verdict(2.1, 1.0) == "yes" and verdict(-2.1, 1.0) == "no"
    assert verdict(1.9, 1.0) == "level" and verdict(-1.9, 1.0) == "level" and verdict(5.0, math.nan) == "level"


def test_cells_have_the_known_paired_differences(run_dir):
    row = pattern_row(run_dir)
    assert (row["task"], row["samples"], row["horizon"], row["metric_name"]) == ("halfcheetah", 10000, 2, "|θ|")
    cells = row["cells"]
    total = cells["Residual total > prior's"]
    assert (total.n, total.higher, total.verdict) == (4, 4, "yes")
    assert total.mean == pytest.approx(11.5) and total.se == pytest.approx(math.sqrt(5 / 3) / 2)

    addon = cells["add-on improves (Residual vs prior)"]  # −10+s − (−20): 10, 11, 12, 13
    assert addon.mean == pytest.approx(11.5) and addon.metric == pytest.approx((0.24, 0.10))
    assert addon.text("|θ|").startswith("yes: |θ| 0.240 → 0.100, add-on +11.5 (SE 0.6)")

    greedy = cells["Residual > Greedy"]  # Residual − Greedy: −3, +3, −4, +4
    assert (greedy.mean, greedy.higher, greedy.verdict) == (0.0, 2, "level")
    full = cells["Residual > Full"]
    assert full.mean == pytest.approx(-500.0 + 11.5) and full.verdict == "no" and full.higher == 0
    guided = cells["Residual > Guided"]  # only the seeds both ran: 0 and 1, +2 each
    assert (guided.n, guided.mean, guided.se, guided.verdict) == (2, 2.0, 0.0, "yes")
    absent = ("Valued", "Residual-SAC (200K)", "Fulltask-SAC (200K)", "Residual-SAC (long)")
    for header in ["few-shot > Greedy"] + [f"Residual > {name}" for name in absent]:
        assert cells[header] is None


def test_the_long_residual_sac_row_has_its_own_column(run_dir):
    # residual-sac-long on seeds 1-3: Residual minus it is +5, −1, +3 (mean 7/3, std √(28/3), SE √(28/9))
    for seed, d in zip((1, 2, 3), (5.0, -1.0, 3.0), strict=True):
        _episode(run_dir, "residual-sac-long", seed, (200.0, 300.0, 400.0)[seed - 1] + 10.0 + seed - d)
    cells = pattern_row(run_dir)["cells"]
    cell = cells["Residual > Residual-SAC (long)"]
    assert (cell.n, cell.higher, cell.verdict) == (3, 2, "level")
    assert cell.mean == pytest.approx(7 / 3) and cell.se == pytest.approx(math.sqrt(28 / 9))
    assert cells["Residual > Residual-SAC (200K)"] is None  # the 200K row is another method


def test_markdown_and_cli(run_dir, capsys):
    table = pattern_markdown([pattern_row(run_dir)])
    header, rule, line = table.splitlines()
    assert header.count("|") == rule.count("|") == line.replace("\\|", "").count("|") == len(COMPARISONS) + 2
    assert "K = 10000, T = 2" in line and line.count(NOT_RUN) == 5 and "\\|θ\\| 0.240 → 0.100" in line

    assert cli(["pattern", str(run_dir)]) == 0
    assert capsys.readouterr().out.strip() == table
    assert cli(["pattern", str(run_dir / "nowhere")]) == 2
    assert "is not a run directory: it has no run.json" in capsys.readouterr().err

    edited = episode_path(run_dir, "residual", 0)  # an episode changed after the run sealed it
    edited.write_text(edited.read_text().replace('"total": 110.0', '"total": 999.0'))
    assert cli(["pattern", str(run_dir)]) == 2
    assert "does not match its SHA-256 checksum" in capsys.readouterr().err


def test_a_comparison_without_shared_seeds_is_not_a_cell(run_dir):
    _episode(run_dir, "valued", 7, 1.0)  # seed 7: no other method ran it
    row = pattern_row(run_dir, (PatternComparison("Residual > Valued", "residual", "valued"),))
    assert row["seeds"]["valued"] == 1 and row["cells"]["Residual > Valued"] is None
    assert compare({"prior": []}, PatternComparison("x", "residual", "prior")) is None
    one = {m: [{"seed": 0, "result": {"total": t}}] for m, t in (("prior", 1.0), ("residual", 3.0))}
    assert compare(one, COMPARISONS[0]).text() == "level: +2.0 (no SE: one seed), higher on 1 of 1"
