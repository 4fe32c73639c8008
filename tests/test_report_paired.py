"""The report's paired differences: against the prior and against Greedy-MPPI, with known answers."""

import pytest

from residual_mppi_gym.eval.report import paired_differences, results_markdown, summarize


def _episodes(totals: dict[str, list[float]]) -> dict[str, list[dict]]:
    return {
        method: [
            {"seed": seed, "result": {"total": total, "basic": total, "metric": 0.0, "addon": 0.0, "planning_ms": 1.0}}
            for seed, total in enumerate(values)
        ]
        for method, values in totals.items()
    }


def test_paired_against_greedy_has_its_own_section_with_known_numbers():
    episodes = _episodes({"prior": [1.0, 2.0, 3.0], "greedy": [2.0, 4.0, 3.0], "residual": [3.0, 4.0, 7.0]})
    by_greedy = paired_differences(episodes, baseline="greedy")
    # residual − greedy on seeds 0, 1, 2
    diffs = [1.0, 0.0, 4.0]
    mean = sum(diffs) / 3
    se = (sum((d - mean) ** 2 for d in diffs) / 2) ** 0.5 / 3**0.5
    assert by_greedy["residual"] == {"n": 3, "mean": pytest.approx(mean), "se": pytest.approx(se)}
    assert by_greedy["prior"]["mean"] == pytest.approx(-1.0)  # prior - greedy = [-1, -2, 0]
    identity = {"task": "halfcheetah", "env_id": "HalfCheetah-v5", "samples": 10, "horizon": 2, "dynamics": "learned"}
    text = results_markdown(summarize(episodes), identity, paired_differences(episodes), {"residual": by_greedy["residual"]})
    assert "## Paired differences against the prior" in text
    section = text.split("## Paired differences against Greedy-MPPI")[1]
    assert "| Policy | n | Total − Greedy-MPPI | SE |" in section
    assert f"| Residual-MPPI | 3 | {mean:+.1f} | {se:.1f} |" in section


def test_no_greedy_section_without_greedy_episodes():
    episodes = _episodes({"prior": [1.0, 2.0], "residual": [3.0, 4.0]})
    assert paired_differences(episodes, baseline="greedy") == {}
    identity = {"task": "halfcheetah", "env_id": "HalfCheetah-v5", "samples": 10, "horizon": 2, "dynamics": "learned"}
    text = results_markdown(summarize(episodes), identity, paired_differences(episodes), {})
    assert "against Greedy-MPPI" not in text and "## Paired differences against the prior" in text
