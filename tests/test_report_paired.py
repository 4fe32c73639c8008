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


def test_side_by_side_sets_the_papers_total_beside_this_runs_with_known_numbers():
    episodes = _episodes({"prior": [1.0, 2.0, 3.0], "greedy": [2.0, 4.0, 3.0]})
    episodes["residual-sac"] = [
        {"seed": 0, "result": {"total": 5.0, "basic": 5.0, "metric": 0.0, "addon": 0.0, "planning_ms": 0.0}}
    ]
    identity = {"task": "halfcheetah", "env_id": "HalfCheetah-v5", "samples": 10, "horizon": 2, "dynamics": "learned"}
    by_prior = paired_differences(episodes)
    by_greedy = {m: r for m, r in paired_differences(episodes, baseline="greedy").items() if m != "prior"}
    section = results_markdown(summarize(episodes), identity, by_prior, by_greedy).split("## Side by side")[1]
    # the paper's HalfCheetah Table 1: Prior 1000.7 ± 88.8, Greedy 1939.9 ± 134.7, Residual-SAC (200K) -265.0 ± 919.0
    assert "| Prior Policy | 1000.7 ± 88.8 | 2.0 ± 0.8 | 3 | — | — | 1 |" in section  # the report leaves prior − Greedy out
    assert "| Greedy-MPPI | 1939.9 ± 134.7 | 3.0 ± 0.8 | 3 | +1.0 (0.6) | — | 1 |" in section
    # one seed in common: SE nan, printed as such
    assert "| Residual-SAC | -265.0 ± 919.0 | 5.0 ± 0.0 | 1 | +4.0 (nan) | +3.0 (nan) | 0 |" in section


def test_no_side_by_side_for_a_task_without_the_papers_numbers():
    episodes = _episodes({"prior": [1.0, 2.0]})
    identity = {"task": None, "env_id": "MyEnv-v0", "samples": 10, "horizon": 2, "dynamics": "learned"}
    assert "## Side by side" not in results_markdown(summarize(episodes), identity, paired_differences(episodes))
