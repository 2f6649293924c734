"""logger=wandb: Weights & Biases offline runs beside the CSV / TensorBoard files, never online.

The offline run is read back from its `run-<id>.wandb` file: a LevelDB-style log of protobuf
`Record`s (wandb.proto), the same file `wandb sync` uploads. wandb >= 0.2x has no Python reader
for it any more (the Go core reads it), so `wandb_records` below is one: a W&B header, then 32 KiB
blocks of chunks, each with a 7-byte header (crc32, length, FULL / FIRST / MIDDLE / LAST).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import struct
import subprocess
import sys
import zlib
from pathlib import Path
from typing import Any

import pytest
from helpers import TINY

wandb = pytest.importorskip("wandb")

ARGS = [*TINY, "agent=rad", "logger=wandb"]
ONE_LINE_MISSING = "error: logger=wandb needs the wandb package; allowed: pip install '.[wandb]'"


def wandb_env(home: Path) -> dict[str, str]:
    """Offline, silent, every wandb file under `home`, and any network attempt fails at once."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_") and "proxy" not in k.lower()}
    dead = "http://127.0.0.1:9"  # the discard port: nothing listens, a connection is refused
    env.update(
        WANDB_MODE="offline", WANDB_SILENT="true", WANDB_DIR=str(home), WANDB_CONFIG_DIR=str(home / "config"),
        WANDB_CACHE_DIR=str(home / "cache"), WANDB_DATA_DIR=str(home / "data"), WANDB_BASE_URL=dead,
        WANDB__DISABLE_STATS="true",  # no system-metrics sampler: the machine's cores are busy
        HTTP_PROXY=dead, HTTPS_PROXY=dead, http_proxy=dead, https_proxy=dead,
        HYDRA_FULL_ERROR="0", OMP_NUM_THREADS="1",
    )
    home.mkdir(parents=True, exist_ok=True)
    return env


def cli(run_dir: Path, *extra: str, home: Path, prelude: str = "") -> subprocess.CompletedProcess:
    """python -m s2r_lightning.train ... (after `prelude`, Python run first in the same process)."""
    args = [*ARGS, f"run_dir={run_dir}", *extra]
    code = f"{prelude}\nimport sys\nfrom s2r_lightning.train import main\nsys.argv = ['s2r-train', *{args!r}]\nmain()"
    return subprocess.run([sys.executable, "-c", code], cwd=run_dir.parent, env=wandb_env(home),
                          capture_output=True, text=True, timeout=300)


def wandb_records(path: Path) -> list[Any]:
    """Every Record of an offline run's .wandb file, checking each chunk's CRC."""
    from wandb.proto import wandb_internal_pb2 as pb

    block = 32768
    data = path.read_bytes()
    assert data[:4] == b":W&B", data[:8]
    records, pos, buf = [], 7, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:  # a block's tail too short for a chunk header is zero padding
            pos += left
            continue
        crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0 and length == 0:
            pos += left
            continue
        chunk = data[pos + 7:pos + 7 + length]
        assert len(chunk) == length, f"truncated chunk at byte {pos}"
        assert zlib.crc32(bytes([kind]) + chunk) & 0xFFFFFFFF == crc, f"bad CRC at byte {pos}"
        pos += 7 + length
        buf = chunk if kind in (1, 2) else buf + chunk  # FULL / FIRST start a record
        if kind in (1, 4):  # FULL / LAST end it
            rec = pb.Record()
            rec.ParseFromString(buf)
            records.append(rec)
    return records


def offline_runs(run_dir: Path) -> list[Path]:
    return sorted((run_dir / "wandb").glob("offline-run-*"))


def history(records: list[Any]) -> list[dict[str, Any]]:
    return [{item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in r.history.item}
            for r in records if r.WhichOneof("record_type") == "history"]


def of_kind(records: list[Any], kind: str) -> list[Any]:
    return [getattr(r, kind) for r in records if r.WhichOneof("record_type") == kind]


def csv_points(run_dir: Path, key: str) -> list[tuple[float, float]]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return [(float(r["env_step"]), float(r[key])) for r in csv.DictReader(f) if r[key] != ""]


def points(rows: list[dict[str, Any]], key: str) -> list[tuple[float, float]]:
    return [(float(r["env_step"]), float(r[key])) for r in rows if key in r]


@pytest.fixture(scope="module")
def first_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("wandb_run")
    run_dir = root / "run"
    proc = cli(run_dir, home=root / "wandb_home")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


def test_offline_run_logs_the_metrics_against_env_steps(first_run: Path) -> None:
    run_id = (first_run / "wandb_run_id").read_text().strip()
    runs = offline_runs(first_run)
    assert [p.name.rsplit("-", 1)[-1] for p in runs] == [run_id]  # one offline run, in run_dir
    records = wandb_records(runs[0] / f"run-{run_id}.wandb")
    (run,) = of_kind(records, "run")
    assert run.run_id == run_id and run.project == "s2r-lightning"
    assert run.run_group == "cup_catch/rad/default" and run.display_name == "run"  # run_dir's name
    rows = history(records)
    assert rows and all("env_step" in r for r in rows)
    assert not any("updates" in r or "episodes" in r for r in rows)  # counters are no curves
    # The same points as metrics.csv, at the same env steps (wandb's own _step is only a counter).
    evals = points(rows, "eval/episode_return")
    assert [s for s, _ in evals] == [0.0, 80.0, 160.0]
    for key in ("eval/episode_return", "train/episode_return", "train/critic_loss", "train/alpha"):
        ours, theirs = points(rows, key), csv_points(first_run, key)
        assert ours and [s for s, _ in ours] == [s for s, _ in theirs], key
        assert [v for _, v in ours] == pytest.approx([v for _, v in theirs], rel=1e-6), key
    # the resolved config, nested as W&B shows it
    config = {item.key or "/".join(item.nested_key): json.loads(item.value_json)
              for c in of_kind(records, "config") for item in c.update}
    assert config["agent"]["name"] == "rad" and config["steps"] == 160
    assert config["logger"]["wandb"]["mode"] == "offline"
    (exit_rec,) = of_kind(records, "exit")
    assert exit_rec.exit_code == 0  # finished when training ended


def test_resume_continues_the_same_wandb_run(first_run: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(first_run, run_dir, symlinks=True)
    run_id = (run_dir / "wandb_run_id").read_text().strip()
    proc = cli(run_dir, "resume=last", "steps=240", home=tmp_path / "wandb_home")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (run_dir / "wandb_run_id").read_text().strip() == run_id
    runs = offline_runs(run_dir)
    assert len(runs) == 2 and all(p.name.endswith(f"-{run_id}") for p in runs)  # `wandb sync` joins them
    second = wandb_records(runs[1] / f"run-{run_id}.wandb")
    assert [r.run_id for r in of_kind(second, "run")] == [run_id]
    evals = points(history(second), "eval/episode_return")
    assert [s for s, _ in evals] == [240.0]  # the curve goes on from the checkpoint's 160 env steps
    assert min(float(r["env_step"]) for r in history(second)) > 160


def test_a_new_run_gets_a_new_id(first_run: Path, tmp_path: Path) -> None:
    # no checkpoint: the run starts afresh, the earlier start's W&B files are moved aside
    run_dir = tmp_path / "run"
    shutil.copytree(first_run, run_dir, symlinks=True, ignore=shutil.ignore_patterns("checkpoints"))
    old = (run_dir / "wandb_run_id").read_text().strip()
    proc = cli(run_dir, "steps=8", "eval.every=8", home=tmp_path / "wandb_home")
    assert proc.returncode == 0, proc.stderr[-3000:]
    new = (run_dir / "wandb_run_id").read_text().strip()
    assert new != old and [p.name.rsplit("-", 1)[-1] for p in offline_runs(run_dir)] == [new]
    assert (run_dir / "abandoned_start" / "wandb_run_id").read_text().strip() == old


def test_a_bad_mode_is_one_line_and_exit_2(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = cli(run_dir, "logger.wandb.mode=onlin", home=tmp_path / "wandb_home")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: logger.wandb.mode='onlin' is invalid; allowed: offline, online, disabled"]
    assert not run_dir.exists()


def test_missing_wandb_package_is_one_line_and_exit_2(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    # sys.modules["wandb"] = None: every `import wandb` raises ImportError, as if not installed
    proc = cli(run_dir, home=tmp_path / "wandb_home", prelude="import sys; sys.modules['wandb'] = None")
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert proc.stderr.strip().splitlines() == [ONE_LINE_MISSING]
    assert not run_dir.exists()  # refused before the run touched the disk


def test_missing_wandb_package_in_process(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from s2r_lightning.config import ConfigError
    from s2r_lightning.loggers import wandb_logger

    monkeypatch.setitem(sys.modules, "wandb", None)
    config = {"run_dir": str(tmp_path), "logger": {"wandb": {}}, "task": {"name": "t"},
              "agent": {"name": "a"}, "setting": {"name": "s"}}
    with pytest.raises(ConfigError) as err:
        wandb_logger(config, resuming=False)
    assert f"error: {err.value}" == ONE_LINE_MISSING
