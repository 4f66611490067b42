"""Claims as data (dbql_cli/report/claims.py): a synthetic sweep whose verdicts are known, the
thesis's claims file, and wrong claims files failing in one line."""

from __future__ import annotations

import os
import shutil
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from report_fixtures import dsmc_rows, write_run

from dbql_cli.cli import main
from dbql_cli.errors import DbqlError
from dbql_cli.report import claims

CHECKPOINTS = list(range(100, 1001, 100))
LEARNS = [0.0, 0.0, 0.2, 0.5, 0.8, 1.0, 1.0, 1.0, 1.0, 1.0]
NEVER = [0.0] * 10
REFERENCES = {"optimal": (1.0, 90.0), "random": (0.0, -5.0)}


def _run(root, name, grp, ret=None, **kw):
    ret = ret if ret is not None else [100.0 * g - 5.0 for g in grp]
    write_run(
        root / name,
        np.full(1000, 10.0),
        dsmc=dsmc_rows(CHECKPOINTS, grp, ret, **REFERENCES),
        **kw,
    )


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("claims")
    for seed in (1, 2, 3):
        elevators = {"env": "elevators", "seed": seed}
        _run(root, f"dbql-{seed}", LEARNS, agent="dbql", **elevators)
        # the faithful (unmasked) and the masked DQN share env, agent, exploration, n and seed:
        # the report tells them apart by the setting that differs
        _run(root, f"dqn-{seed}", LEARNS, agent="dqn", extra_config={"agent.mask": False}, **elevators)
        _run(root, f"dqnm-{seed}", NEVER, agent="dqn", extra_config={"agent.mask": True}, **elevators)
        _run(root, f"icm-{seed}", LEARNS if seed < 3 else NEVER, agent="dbql", exploration="icm", **elevators)
        for n in (1, 2, 3):  # higher n, higher return at every checkpoint until all converge
            ret = [min(90.0, -5.0 + 12.0 * n * (i + 1)) for i in range(10)]
            _run(root, f"dp{n}-{seed}", NEVER, ret, env="racetrack", agent="dbql_dp", n=n, seed=seed)
    return root


CLAIMS = """
source: synthetic.txt
claims:
  - {id: dbql-learns, line: 1, says: DBQL learns, cell: {env: elevators, agent: dbql, exploration: egreedy}, expect: learns}
  - id: dqn-does-not-learn
    says: MoGym's DQN does not learn
    setting: unmasked
    cell: {env: elevators, agent: dqn, agent.mask: false}
    expect: does_not_learn
  - {id: masked-dqn-does-not-learn, says: x, cell: {env: elevators, agent: dqn, agent.mask: true}, expect: does_not_learn}
  - {id: icm-learns, says: x, cell: {env: elevators, exploration: icm}, expect: learns}
  - {id: icm-reaches-on-two, says: x, cell: {env: elevators, exploration: icm}, expect: reaches, seeds: 2}
  - {id: rnd-learns, says: x, cell: {env: elevators, exploration: rnd}, expect: learns}
  - id: dp-improves
    says: x
    measure: return
    cell: {env: racetrack, agent: dbql_dp}
    expect: {improves_with_n: strict}
  - id: dbql-beats-icm
    says: x
    cell: {env: elevators, agent: dbql, exploration: egreedy}
    expect: {better_than: {env: elevators, exploration: icm}}
  - id: masked-beats-dbql
    says: x
    cell: {env: elevators, agent: dqn, agent.mask: true}
    expect: {better_than: {env: elevators, agent: dbql, exploration: egreedy}}
  - id: dqn-ambiguous
    says: x
    cell: {env: elevators, agent: dqn}
    expect: learns
  - {id: preset-missing, says: x, preset: thesis_exploration, cell: {env: elevators, exploration: egreedy}, expect: learns}
"""

EXPECTED = {
    "dbql-learns": "reproduced",
    "dqn-does-not-learn": "contradicted",
    "masked-dqn-does-not-learn": "reproduced",
    "icm-learns": "inconclusive",
    "icm-reaches-on-two": "reproduced",
    "rnd-learns": "not run",
    "dp-improves": "reproduced",
    "dbql-beats-icm": "inconclusive",
    "masked-beats-dbql": "contradicted",
    "dqn-ambiguous": "inconclusive",
    "preset-missing": "not run",
}


def test_a_synthetic_sweep_gives_exactly_the_known_verdicts(sweep, tmp_path):
    path = tmp_path / "claims.yaml"
    path.write_text(CLAIMS)
    out = tmp_path / "report"
    assert (
        main(["report", str(sweep), "--out", str(out), "--claims", str(path), "--figures", "none", "-q"]) == 0
    )
    found = pd.read_csv(out / "tables" / "claims.csv").set_index("id")
    assert found["verdict"].to_dict() == EXPECTED
    assert "seeds disagree: 2/3" in found.loc["icm-learns", "reason"]
    assert "spans ½" in found.loc["dbql-beats-icm", "reason"]
    assert "matches 2 configurations" in found.loc["dqn-ambiguous", "reason"]
    assert "final GRP at H = 100 per seed: 1.00, 1.00, 1.00" in found.loc["dqn-does-not-learn", "shows"]
    assert found.loc["dp-improves", "shows"].startswith("n=2 vs n=1: strict")
    order = pd.read_csv(out / "tables" / "claims.csv")["verdict"].tolist()
    assert order.index("not run") == len(order) - 2  # the claims decided first, not run last
    assert (out / "tables" / "claims.md").is_file()
    page = (out / "report.html").read_text()
    # the claims first, then the summary, then everything else
    assert page.index('id="table-claims"') < page.index('id="table-summary"') < page.index("Parameters and")
    summary = pd.read_csv(out / "tables" / "summary.csv")
    masked = summary[summary["configuration"].str.contains("agent.mask=True")]
    assert masked["learned_seeds"].tolist() == [0]
    icm = summary[summary["configuration"].str.startswith("dbql · icm")]
    assert icm["learned_seeds"].tolist() == [2]
    # the stability table: per seed the final GRP and the share of the last 20 % (2 of 10
    # checkpoints) at or above 90 % of the optimal GRP
    stability = pd.read_csv(out / "tables" / "stability.md", sep="|", skiprows=2, skipinitialspace=True)
    row = stability[stability.iloc[:, 2].str.strip() == "dbql · icm · n=1"].iloc[0]
    assert row.iloc[3].strip() == "1.000 / 1.000 / 0.000" and row.iloc[4].strip() == "1.00 / 1.00 / 0.00"


def test_the_thesis_claims_file_reads_and_covers_the_issue(sweep):
    stated = claims.read("thesis")
    ids = {c.id for c in stated}
    assert {"elevators-dqn", "elevators-dbql", "firewire-dqn", "blocksworld-goexplore_icm"} <= ids
    assert {c.outcome for c in stated} == set(claims.OUTCOMES)
    dqn = next(c for c in stated if c.id == "elevators-dqn")
    assert dqn.cell["agent.mask"] is False and "unmasked" in dqn.setting  # the thesis's setting
    assert next(c for c in stated if c.id == "blocksworld-goexplore_icm").seeds == 2


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("claims:\n  - {id: a, says: x, cell: {env: elevatorz}, expect: learns}", "unknown env 'elevatorz'"),
        ("claims:\n  - {id: a, says: x, cell: {env: elevators}, expect: learn}", "unknown outcome 'learn'"),
        ("claims:\n  - {id: a, says: x, cell: {agent.maks: true}, expect: learns}", "unknown cell key"),
        (
            "claims:\n  - {id: a, says: x, cell: {env: elevators}, expect: learns, sede: 2}",
            "unknown key 'sede'",
        ),
        (
            "claims:\n  - {id: a, says: x, cell: {env: elevators}, expect: {improves_with_n: fast}}",
            "strict or partial",
        ),
        ("claims: [", "unreadable"),
    ],
)
def test_a_wrong_claims_file_fails_in_one_line(sweep, tmp_path, capsys, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(textwrap.dedent(text))
    with pytest.raises(DbqlError, match=message):
        claims.read(str(path))
    out = tmp_path / "out"
    assert main(["report", str(sweep), "--out", str(out), "--claims", str(path), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message.split("'")[0] in err, err
    assert not out.exists()  # failed before any work


def test_an_unknown_claims_name_lists_the_available_ones(sweep, capsys):
    assert main(["report", str(sweep), "--claims", "no_such_claims", "-q"]) == 2
    assert "available: thesis" in capsys.readouterr().err


@pytest.mark.skipif(
    shutil.which("chromium") is None, reason="Chromium not installed (apt-get install -y chromium)"
)
def test_the_first_screen_shows_claims_and_summary_without_horizontal_scrolling(sweep, tmp_path):
    out = tmp_path / "report"
    thesis = claims.CLAIMS_DIR / "thesis.yaml"  # the real file: long sentences in narrow columns
    assert (
        main(["report", str(sweep), "--out", str(out), "--claims", str(thesis), "--figures", "none", "-q"])
        == 0
    )
    shot = tmp_path / "first_screen.png"
    script = Path(__file__).resolve().parents[1] / "scripts" / "screenshot_report.sh"
    res = subprocess.run(
        ["bash", str(script), str(out), str(shot)],
        env={**os.environ, "SCREEN_HEIGHT": "800"},
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert 'data-lead-fits="yes 2 tables at 1280 px"' in res.stdout, res.stdout
    with Image.open(shot) as im:
        assert im.size == (1280, 800)
