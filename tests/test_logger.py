"""``logger=[csv,tensorboard|mlflow]`` against the real tools: TensorBoard's event files read
back with its EventAccumulator, a real ``mlflow server`` (sqlite) queried with
``mlflow.search_runs``, and a server that is down (one warning, a complete run directory)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pandas as pd
import pytest
import yaml

from dbql_cli.cli import main
from dbql_cli.logger import BOOKKEEPING, flatten
from dbql_cli.train import COLUMNS

TINY = ["env=cdrive2", "agent=dbql", "train.progress=none", "train.episodes=120"]
TINY += ["train.checkpoint_every_episodes=60", "dsmc.method=exact", "dsmc.horizons=[20]"]
METRICS = [c for c in COLUMNS if c not in BOOKKEEPING]


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def run(*args: str) -> None:
    assert main(["run", *args]) == 0


def episodes(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "episodes.csv")


def expected_metrics(run_dir: Path, every: int = 1) -> dict[str, pd.Series]:
    """What a tracker must hold: every metric column, and the SMA-100 of the return (over every
    episode), at every ``every``-th episode."""
    df = episodes(run_dir).set_index("episode")
    # (a cell without a value, a diagnostic of an episode without a learning step, is not logged)
    out = {f"train/{c}": df[c].astype(float).dropna() for c in METRICS}
    out["train/sma100_return"] = df["return"].rolling(100, min_periods=1).mean()
    return {tag: values[values.index % every == 0] for tag, values in out.items()}


def checkpoint_rows(run_dir: Path) -> pd.DataFrame:
    rows = pd.read_csv(run_dir / "dsmc.csv")
    return rows[rows.checkpoint.notna()]


def test_tensorboard_round_trip_and_the_same_episodes(tmp_path, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run(*TINY, "dsmc.every_checkpoint=true", "logger=[csv,tensorboard,mlflow]", "hydra.run.dir=tb")
    run(*TINY, "dsmc.every_checkpoint=true", "hydra.run.dir=plain")
    # Logging does not change results: the same episodes (wall_time is measured time).
    with_tb, plain = (episodes(tmp_path / d).drop(columns="wall_time") for d in ("tb", "plain"))
    assert with_tb.to_csv(index=False) == plain.to_csv(index=False)
    assert not (tmp_path / "plain" / "tb").exists()

    # `dbql dsmc` later adds a horizon; its results go to the same run's event files.
    assert main(["dsmc", "tb", "--horizon", "10", "--method", "exact", "--no-progress"]) == 0
    assert len(list((tmp_path / "tb" / "tb").glob("events.out.tfevents.*"))) == 2
    ea = EventAccumulator(str(tmp_path / "tb" / "tb"), size_guidance={"scalars": 0})
    ea.Reload()
    for tag, values in expected_metrics(tmp_path / "tb").items():
        events = ea.Scalars(tag)
        assert [e.step for e in events] == list(values.index), tag
        assert [e.value for e in events] == pytest.approx(list(values), rel=1e-5, abs=1e-6), tag
    rows = checkpoint_rows(tmp_path / "tb")
    for h in (20, 10):
        mine = rows[rows.horizon.astype(str) == str(h)].sort_values("episode")
        for measure in ("grp", "return"):
            events = ea.Scalars(f"dsmc/{measure}/exact/h{h}")
            assert [e.step for e in events] == [60, 120] == list(mine.episode)
            assert [e.value for e in events] == pytest.approx(list(mine[measure]), rel=1e-6)
    assert "_hparams_/session_start_info" in ea.Tags()["tensors"]  # the composed config

    # The same run's MLflow store (mlruns/ in the working directory) has every 100th episode,
    # MLflow's own default, while TensorBoard had every one; episodes.csv is attached whole.
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")
    client = MlflowClient((tmp_path / "mlruns").as_uri())
    run_id = json.loads((tmp_path / "tb" / "mlflow.json").read_text())["run_id"]
    expected = expected_metrics(tmp_path / "tb", every=100)
    assert list(expected["train/return"].index) == [100]
    for tag, values in expected.items():
        history = sorted((m.step, m.value) for m in client.get_metric_history(run_id, tag))
        assert [s for s, _ in history] == list(values.index), tag
        assert [v for _, v in history] == pytest.approx(list(values), rel=1e-5, abs=1e-6), tag
    local = client.download_artifacts(run_id, "episodes.csv", str(tmp_path / "dl"))
    assert Path(local).read_text() == (tmp_path / "tb" / "episodes.csv").read_text()


def test_a_resumed_run_continues_its_mlflow_run(tmp_path, monkeypatch):
    """`dbql run --resume` attaches to the run of mlflow.json: one MLflow run, whose metrics
    go on where the first part stopped (the SMA-100 over both parts), FINISHED at the end."""
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # for this test's client (dbql sets its own)
    args = [*TINY, "logger=[csv,mlflow]", "logger.every_episodes=10", "train.episodes=60"]
    run(*args, "hydra.run.dir=r")
    first = json.loads((tmp_path / "r" / "mlflow.json").read_text())
    assert main(["run", "--resume", str(tmp_path / "r"), "train.episodes=120"]) == 0
    assert json.loads((tmp_path / "r" / "mlflow.json").read_text()) == first
    client = MlflowClient((tmp_path / "mlruns").as_uri())
    (only,) = client.search_runs([first["experiment_id"]])
    assert only.info.run_id == first["run_id"] and only.info.status == "FINISHED"
    for tag, values in expected_metrics(tmp_path / "r", every=10).items():
        history = sorted((m.step, m.value) for m in client.get_metric_history(first["run_id"], tag))
        assert [s for s, _ in history] == list(values.index), tag
        assert [v for _, v in history] == pytest.approx(list(values), rel=1e-5, abs=1e-6), tag
    assert list(expected_metrics(tmp_path / "r", every=10)["train/return"].index) == list(range(10, 121, 10))


def test_progress_line_and_mlflow_run_name_tell_the_variants_of_a_cell_apart(tmp_path, monkeypatch):
    """A preset runs MoGym's unmasked DQN beside the masked one, and separate values beside
    the faithful curiosity cells; a run's label (paths.run_label) names the variant, in the
    log and as the MLflow run's name."""
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # for this test's client (dbql sets its own)
    client = MlflowClient((tmp_path / "mlruns").as_uri())
    variants = [
        (["agent=dqn", "agent.mask=true"], "masked", "dqn-egreedy"),
        (["agent=dqn", "agent.mask=false"], "unmasked", "dqn(unmasked)-egreedy"),
        (["exploration=rnd"], "faithful", "dbql-rnd"),
        (["exploration=rnd", "exploration.separate_values=true"], "separate", "dbql-rnd(separate)"),
    ]
    for overrides, name, label in variants:
        run("env=cdrive2", *overrides, "train.episodes=20", "train.progress=log",
            "seed=1", "logger=[csv,mlflow]", f"hydra.run.dir={name}")  # fmt: skip
        want = f"cdrive2/{label}-n1/seed1"
        log = (tmp_path / name / "dbql.log").read_text()
        assert f"{want} ep " in log and ("(" in log.split(" ep ")[0]) == ("(" in label)
        run_id = json.loads((tmp_path / name / "mlflow.json").read_text())["run_id"]
        assert client.get_run(run_id).info.run_name == want


def test_an_unknown_logger_is_one_line(capsys):
    assert main(["run", "env=cdrive2", "logger=[csv,wandb]"]) != 0
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and "unknown logger 'wandb'; allowed: csv, mlflow, tensorboard" in err


def test_trackers_are_imported_only_when_chosen():
    code = "import sys, dbql_cli.run_app, dbql_cli.train, dbql_cli.dsmc.runner; "
    code += "print(sorted({m.split('.')[0] for m in sys.modules} & {'tensorboard', 'mlflow'}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def mlflow_server(tmp_path_factory):
    import mlflow  # noqa: F401  the `mlflow` extra: make install and CI install it (a test must not skip)

    root, port = tmp_path_factory.mktemp("mlflow-server"), _free_port()
    cmd = [str(Path(sys.executable).with_name("mlflow")), "server", "--workers", "1"]
    cmd += [
        "--backend-store-uri",
        f"sqlite:///{root}/mlflow.db",
        "--artifacts-destination",
        str(root / "art"),
    ]
    cmd += ["--host", "127.0.0.1", "--port", str(port)]
    # Without MLflow 3's job runner (GenAI jobs, not tracking): it starts 7 huey consumer
    # processes that import mlflow and poll, ~40 s of CPU over this fixture's life.
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    with open(root / "server.log", "w") as logfile:
        server = subprocess.Popen(
            cmd, stdout=logfile, stderr=subprocess.STDOUT, start_new_session=True, env=env
        )
    uri = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:
            with contextlib.suppress(OSError):
                if urllib.request.urlopen(f"{uri}/health", timeout=2).status == 200:
                    break
            if server.poll() is not None or time.monotonic() > deadline:
                pytest.fail("mlflow server did not start:\n" + (root / "server.log").read_text()[-2000:])
            time.sleep(0.5)
        yield uri
    finally:
        os.killpg(server.pid, signal.SIGKILL)  # the server and its worker
        server.wait(timeout=30)


def test_mlflow_multirun_dsmc_and_report_against_a_server(tmp_path, mlflow_server, monkeypatch):
    import mlflow
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_server)
    # 40 episodes a job, every 4th to the server (logger.every_episodes over MLflow's default 100)
    args = [*TINY, "train.episodes=40", "train.checkpoint_every_episodes=20", "seed=1,2"]
    args += ["logger=[csv,mlflow]", f"logger.tracking_uri={mlflow_server}", "logger.every_episodes=4"]
    run("-m", *args, "logger.flush_every_seconds=0.2")
    (sweep,) = tmp_path.glob("outputs/multirun/*/*")
    jobs = sorted(p.parent for p in sweep.glob("*/episodes.csv"))
    assert len(jobs) == 2
    assert main(["dsmc", str(sweep), "--no-progress"]) == 0
    assert main(["report", str(sweep), "--figures", "none", "-q"]) == 0

    client = MlflowClient(mlflow_server)
    runs = mlflow.search_runs(experiment_names=[str(sweep.relative_to(tmp_path))])  # one per multirun
    assert len(runs) == 2 and set(runs.status) == {"FINISHED"}
    for job in jobs:
        ids = json.loads((job / "mlflow.json").read_text())
        (found,) = runs[runs.run_id == ids["run_id"]].to_dict("records")
        config = yaml.safe_load((job / "config.yaml").read_text())
        assert {k: found[f"params.{k}"] for k in flatten(config)} == {
            k: str(v) for k, v in flatten(config).items()
        }
        assert {k: found[f"tags.{k}"] for k in ("env", "agent", "exploration", "n", "seed")} == {
            "env": "cdrive2", "agent": "dbql", "exploration": "egreedy", "n": "1", "seed": str(config["seed"])
        }  # fmt: skip
        for tag, values in expected_metrics(job, every=4).items():
            history = sorted((m.step, m.value) for m in client.get_metric_history(ids["run_id"], tag))
            assert [s for s, _ in history] == list(values.index), tag
            assert [v for _, v in history] == pytest.approx(list(values), rel=1e-5, abs=1e-9), (
                tag
            )  # CSV: %.6g
        rows = checkpoint_rows(job).sort_values("episode")
        history = sorted(
            (m.step, m.value) for m in client.get_metric_history(ids["run_id"], "dsmc/grp/exact/h20")
        )
        assert [s for s, _ in history] == [20, 40] == list(rows.episode)
        assert [v for _, v in history] == pytest.approx(list(rows.grp), rel=1e-12)
        artifacts = {a.path for a in client.list_artifacts(ids["run_id"])}
        assert {"config.yaml", "summary.json", "episodes.csv", "checkpoints", "report"} <= artifacts
        assert [a.path for a in client.list_artifacts(ids["run_id"], "checkpoints")] == [
            "checkpoints/ckpt_0000040.pt"
        ]
        assert "report/report.html" in {a.path for a in client.list_artifacts(ids["run_id"], "report")}
        local = client.download_artifacts(ids["run_id"], "config.yaml", str(tmp_path))
        assert Path(local).read_text() == (job / "config.yaml").read_text()


def test_a_server_that_is_down_gives_one_warning_and_a_complete_run(tmp_path):
    import mlflow  # noqa: F401

    down = f"http://127.0.0.1:{_free_port()}"  # nothing listens there
    run(*TINY, "logger=[csv,mlflow]", f"logger.tracking_uri={down}", "hydra.run.dir=down")
    d = tmp_path / "down"
    warnings = [line for line in (d / "dbql.log").read_text().splitlines() if "[WARNING]" in line]
    assert len(warnings) == 1 and "logger=mlflow failed" in warnings[0], warnings
    assert json.loads((d / "summary.json").read_text())["status"] == "complete"
    assert len(episodes(d)) == 120 and sorted(p.name for p in (d / "checkpoints").iterdir()) == [
        "ckpt_0000060.pt", "ckpt_0000120.pt"
    ]  # fmt: skip
    assert not (d / "mlflow.json").exists()
