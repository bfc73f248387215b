"""Golden fixed-seed runs: a few seconds of each script at tiny sizes, whose numbers a restructure
must leave bitwise equal. A commit meant to change numbers re-records them and says what changed:

    GOLDEN_RECORD=1 python -m pytest tests/test_golden.py

Float results depend on the CPU's vector unit and the torch build, so the comparison is exact on
the kind of machine that recorded them (tests/golden.json names it) and skipped on others."""
import csv
import json
import os
import platform

import pytest
import torch

import baselines as bl
import dreamer_lite as dl
import gamma_progress as gp
import rwm

GOLDEN = os.path.join(os.path.dirname(__file__), "golden.json")
RECORD = os.environ.get("GOLDEN_RECORD") == "1"
def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            return next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        return platform.processor()


MACHINE = f"torch {torch.__version__}, {torch.backends.cpu.get_cpu_capability()}, {cpu_model()}"
TIMING = {"steps_per_s", "steps_per_cpu_s", "sps", "ups", "wall", "wall_s", "run_dir"}

AWML_TINY = ["--steps", "240", "--prefill", "60", "--eval-every", "120", "--val-episodes", "1", "--val-len", "8",
             "--hidden", "8", "--q-hidden", "16", "--batch", "8", "--threads", "1", "--quiet"]
RWM_TINY = ["--max-steps", "60", "--eval-episodes", "1", "--gnn-units", "8", "--embed", "8", "--deter", "16",
            "--groups", "4", "--classes", "4", "--units", "16", "--batch-size", "2", "--seq-len", "4",
            "--prefill", "4", "--horizon", "3", "--imag-starts", "4", "--fig-every", "0", "--quiet",
            "--train-every", "1", "--steps", "120"]


def numbers(rows):
    """metrics.csv rows -> {column: [values]} without the wall-clock columns."""
    return {k: [r[k] for r in rows] for k in rows[0] if k not in TIMING}


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def awml(method, tmp_path):
    argv = AWML_TINY + ["--out", str(tmp_path), "--name", method]
    if method == "gamma":
        summary = gp.train(gp.parse_config(argv))
    else:
        summary = bl.run_one(gp.parse_config(["--method", method] + argv, config_cls=bl.Config))
    rows = read_rows(os.path.join(tmp_path, *([] if method == "gamma" else [method]), method, "metrics.csv"))
    return {"summary": {k: v for k, v in summary.items() if k not in TIMING}, "metrics": numbers(rows)}


def dreamer(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # dreamer_lite writes runs/dreamer_lite/<name> under the working directory
    cfg = dl.Config(env="CartPole-v1", steps=160, prefill=64, deter=16, units=16, groups=4, classes=4,
                    batch_size=2, seq_len=8, train_ratio=16, horizon=4, imag_starts=8, log_every=40,
                    eval_every=80, eval_episodes=1, threads=1, quiet=True, plots=False, name="g")
    summary = dl.train(cfg)
    rows = read_rows(os.path.join(tmp_path, "runs", "dreamer_lite", "g", "metrics.csv"))
    return {"summary": {k: v for k, v in summary.items() if k not in TIMING}, "metrics": numbers(rows)}


def rwm_run(low, tmp_path):
    argv = RWM_TINY + ["--out", str(tmp_path), "--name", low, "--low-level", low, "--ll-prefill", "40"]
    summary = rwm.train(rwm.parse_config(argv))
    rows = read_rows(os.path.join(tmp_path, low, "metrics.csv"))
    ev = summary["eval"]
    return {"metrics": numbers(rows), "table1": ev["table1"], "macro_types": ev["macro_types"]}


CASES = {f"awml_{m}": (lambda m: lambda tmp, mp: awml(m, tmp))(m) for m in bl.METHODS}
CASES["dreamer_cartpole"] = dreamer
CASES.update({f"rwm_{low}": (lambda low: lambda tmp, mp: rwm_run(low, tmp))(low) for low in ("scripted", "learned")})


def canonical(x):
    """JSON round trip (floats keep every bit: repr round-trips), NaN made comparable."""
    return json.loads(json.dumps(x, default=float).replace("NaN", '"nan"'))


@pytest.mark.parametrize("case", list(CASES))
def test_golden_run_is_unchanged(case, tmp_path, monkeypatch):
    torch.set_num_threads(1)  # an earlier test may have left more; some gradients are summed per thread
    got = canonical(CASES[case](tmp_path, monkeypatch))
    stored = json.load(open(GOLDEN)) if os.path.exists(GOLDEN) else {"machine": MACHINE, "cases": {}}
    if RECORD:
        stored["machine"] = MACHINE
        stored["cases"][case] = got
        with open(GOLDEN, "w") as f:
            json.dump(stored, f, indent=1, sort_keys=True)
        return
    if stored["machine"] != MACHINE:
        pytest.skip(f"goldens were recorded on {stored['machine']}, this is {MACHINE}")
    assert case in stored["cases"], f"no golden for {case}: record it with GOLDEN_RECORD=1"
    assert got == stored["cases"][case]

