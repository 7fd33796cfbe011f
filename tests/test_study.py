"""``jbc reproduce``: the study's stages end to end on a tiny profile, cached on the second run.

The end-to-end run takes one to three minutes on two cores (every stage compiles its own programs), so
it is ``slow``; the stage machinery itself is tested in tests/test_pipeline.py by default.
"""

from __future__ import annotations

import json

import pytest

from jbc.experiments.study import PROFILES, Profile, reproduce, study_stages

# one LSS-NL instance, no ENC-DEC, three days of test set, six hours of closed loop after a day (H = 8)
TINY = Profile("tiny", lssnl_points=(300,), encdec_instances=0, test_stop="01-04", days=0.25,
               warmup_days=1.0, mpc_lssnl=1, mpc_encdec=0, oracle=False, lssnl_mpc={"max_iter": 3, "horizon": 8},
               uncertainty_families=("LSS-NL",), uncertainty_levels=("high",))


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    lines = []
    done = reproduce(TINY, out, log=lines.append)
    return out, done, lines


@pytest.mark.slow
def test_the_tiny_study_writes_its_report(study):
    out, done, lines = study
    names = [s.name for s in study_stages(TINY)]
    assert names == ["weather", "lssnl", "forecast", "rb19", "rb19_5", "rb20", "rb21", "mpc_lssnl1", "table",
                     "mpc_lssnl1_fchigh", "uncertainty"]
    assert list(done["results"]) == names and not any(r.cached for r in done["results"].values())
    report = (out / "REPORT.md").read_text()
    for part in ("## Table 2: closed loop", "| LSS-NL1 ", "| RB 19.5 ", "## Findings of the paper, on ours",
                 "one hour ahead", "paper LSS-NL1", "| mpc_lssnl1 | MPC with LSS-NL1 |"):
        assert part in report, part
    assert "**agree**: RB: P grows with the zone setpoint" in report or "**disagree**: RB: P grows" in report
    for fig in ("controllers", "supply_vs_outdoor", "zone_vs_outdoor", "trajectories"):
        assert (out / "table" / f"{fig}.png").is_file() and f"(table/{fig}.png)" in report
    assert (out / "forecast" / "smrae.png").is_file() and (out / "uncertainty" / "uncertainty.png").is_file()
    assert "| LSS-NL1 | high |" in report and "| LSS-NL1 | perfect |" in report
    rows = done["results"]["table"].summary["rows"]
    assert set(rows) == {"RB 19", "RB 19.5", "RB 20", "RB 21", "LSS-NL1"}
    assert rows["LSS-NL1"]["median_step_s"] > 0 and "median_step_s" not in rows["RB 20"]
    assert json.loads((out / "profile.json").read_text())["name"] == "tiny"


@pytest.mark.slow
def test_a_second_run_is_cached_and_an_option_reruns_what_depends_on_it(study, tmp_path):
    out, first, _ = study
    again = reproduce(TINY, out, log=lambda line: None)
    assert all(r.cached for r in again["results"].values()) and again["wall_s"] < 15
    plan = reproduce(TINY, out, dry_run=True)["plan"]
    assert all(r["cached"] for r in plan)
    changed = Profile(**{**TINY.options(), "lssnl_mpc": {"max_iter": 2, "horizon": 8}})
    plan = {r["name"]: r["cached"] for r in reproduce(changed, out, dry_run=True)["plan"]}
    assert plan == {"weather": True, "lssnl": True, "forecast": True, "rb19": True, "rb19_5": True, "rb20": True,
                    "rb21": True, "mpc_lssnl1": False, "table": False, "mpc_lssnl1_fchigh": False,
                    "uncertainty": False}


def test_profiles_and_bad_profiles():
    quick = study_stages(PROFILES["quick"])
    assert [s.name for s in quick] == ["weather", "lssnl", "encdec", "forecast", "rb19", "rb19_5", "rb20", "rb21",
                                       "mpc_oracle",
                                       "mpc_lssnl1", "mpc_enc_dec1", "table", "mpc_lssnl1_fclow",
                                       "mpc_lssnl1_fcmedium", "mpc_lssnl1_fchigh", "uncertainty"]
    full = study_stages(PROFILES["full"])
    assert sum(s.name.startswith("mpc_") for s in full) == 11 + 6 and PROFILES["full"].days == 59
    assert PROFILES["full"].lssnl_points == (4000, 4000, 2000, 2000, 750)  # the paper's
    with pytest.raises(ValueError, match="profile: expected one of"):
        reproduce("medium", "unused", dry_run=True)
    with pytest.raises(ValueError, match="mpc_lssnl / mpc_encdec: expected at most"):
        Profile("bad", lssnl_points=(750,), mpc_lssnl=2)
    with pytest.raises(ValueError, match="uncertainty_families: expected families with an MPC"):
        Profile("bad", encdec_instances=0, mpc_encdec=0)
    ep = study_stages(Profile("ep", plant="energyplus", oracle=False))
    assert "mpc_oracle" not in [s.name for s in ep] and ep[0].options == {"plant": "energyplus"}
    with pytest.raises(ValueError, match="oracle: the oracle is the JAX plant"):
        Profile("ep", plant="energyplus")
    with pytest.raises(ValueError, match="plant: expected 'jax' or 'energyplus'"):
        Profile("bad", plant="trnsys")
    with pytest.raises(ValueError, match="uncertainty_levels: expected levels among"):
        Profile("bad", uncertainty_levels=("perfect",))
    with pytest.raises(ValueError, match="expected at least one model"):
        Profile("none", lssnl_points=(), encdec_instances=0, mpc_lssnl=0, mpc_encdec=0)


def test_cli_dry_run_lists_the_stages(tmp_path, capsys):
    from jbc.cli import main
    from jbc.sims.energyplus import energyplus_available

    assert main(["reproduce", "--dry-run", "--out", str(tmp_path / "q")]) == 0
    out = capsys.readouterr().out
    assert "mpc_oracle" in out and "16 of 16 stages to run" in out and not (tmp_path / "q" / "REPORT.md").exists()
    code = main(["reproduce", "--dry-run", "--plant", "energyplus", "--out", str(tmp_path / "e")])
    if energyplus_available():
        out = capsys.readouterr().out
        assert code == 0 and "rb19_5" in out and "mpc_oracle" not in out
    else:
        assert code == 2 and "energyplus" in capsys.readouterr().err


def test_findings_give_the_runs_measured_reasons():
    """A finding against the paper names the model's own bias in the loop where its diagnostics measured one."""
    from jbc.eval.report import KNOWN_REASONS, comparisons

    def row(p, c, **diag):
        return {"kpis": {"grid_exchange_kw": p, "comfort_violation_k": c}, **diag}

    rows = {"RB 19": row(5.5, 2.3), "RB 19.5": row(5.9, 0.06), "RB 20": row(6.3, 0.0), "RB 21": row(7.2, 0.0),
            "LSS-NL1": row(4.9, 0.09, t_zone_bias_k=-0.14, p_el_bias_kw=-0.42),
            "ENC-DEC1": row(5.6, 1.16, t_zone_bias_k=0.75, p_el_bias_kw=-0.04)}
    found = {f: (ok, why) for f, ok, why in comparisons(rows, None, short=True)}
    ok, why = found["every ENC-DEC MPC keeps C at most about 0.1 K (the paper's largest: 0.105)"]
    assert not ok and "ENC-DEC1's applied blocks predicted the zones 0.75 K warmer" in why
    assert KNOWN_REASONS["short_loops"] in why
    assert found["every LSS-NL MPC keeps C at most about 0.1 K (the paper's largest: 0.105)"] == (True, "")
    ok, why = found["RB 19 keeps C near the paper's 0.135 K"]
    assert not ok and why == KNOWN_REASONS["rb19_comfort"]
    rows["LSS-NL1"] = row(6.5, 0.05, t_zone_bias_k=0.0, p_el_bias_kw=-2.0)
    ok, why = dict((f, (o, w)) for f, o, w in comparisons(rows, None))["every LSS-NL MPC uses less grid energy P "
                                                                       "than RB 19.5"]
    assert not ok and "p_el 2.00 kW below what the plant drew" in why
