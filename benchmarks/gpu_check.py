"""A GPU check in one run: render, train ``small`` and ``paper`` with AMP, evaluate, latency table.

Meant to be run once on a machine with a CUDA GPU, in at most 10 minutes, and to be known to
work before that: ``--device cpu --quick`` runs the same stages at toy sizes in CI.

Stages (each in a fresh process with a time budget; a stage that fails or runs out of time is
recorded in the summary with the end of its error output and the others still run):

1. ``render``: the procedural demo objects (``so3pose.engine.demo.ensure_split``) at 640x480
   (LineMOD intrinsics): several training datasets rendered in parallel processes, one test split.
2. ``train_small``, ``train_paper``: ``so3pose.engine.train.train`` for a few hundred steps
   (``--device``, AMP on CUDA: bfloat16 where supported, else float16 with a GradScaler),
   ``small`` with ``image_scale`` 0.5 and 1024 points, ``paper`` at 640x480 and 12800 points.
   Reported: steps done, time per step after the first, samples/s, mean loss of the first and
   last ten steps, steps with non-finite gradients, peak CUDA memory.
3. ``eval_small``, ``eval_paper``: ``so3pose.engine.evaluate.evaluate`` of each run's last
   checkpoint on the test split (network alone): ADD-S AUC, ADD(-S)-0.1d, ms per image. A few
   hundred steps train far from the accuracy of a full run: this checks that the pipeline runs
   and learns, not what it reaches.
4. ``latency``: the latency table of ``benchmarks/run.py`` with ``--device``.

Writes into ``--out``: ``summary.json`` and ``summary.md`` (rewritten after every stage, so a
killed run keeps what it measured), ``latency.txt`` (the table as printed), ``data/``, ``runs/``,
``eval/`` and one ``<stage>.log`` per stage (its output).

Usage::

    python benchmarks/gpu_check.py --out gpu_check              # on a CUDA machine, <= 10 min
    python benchmarks/gpu_check.py --device cpu --quick --out /tmp/gpu_check   # CI, ~2 min
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
STAGES = ("render", "train_small", "train_paper", "eval_small", "eval_paper", "latency")

FULL: dict[str, Any] = dict(
    size=(480, 640),
    train_sets=8,
    train_images=40,
    test_images=40,
    objects_per_image=(3, 5),
    distance=(0.35, 0.8),
    steps={"small": 300, "paper": 200},
    batch={"small": 8, "paper": 4},
    points={"small": 1024, "paper": None},
    image_scale={"small": 0.5, "paper": 1.0},
    workers=6,
    overrides={},
    eval_frames=40,
    latency=["--repeats", "5"],
    budget_s={"render": 90, "train_small": 120, "train_paper": 150, "eval_small": 45,
              "eval_paper": 60, "latency": 105},
)  # fmt: skip
"""The GPU run: budgets add up to 570 s."""

QUICK: dict[str, Any] = dict(
    size=(96, 128),
    train_sets=1,
    train_images=4,
    test_images=2,
    objects_per_image=(1, 2),
    distance=(0.3, 0.4),
    steps={"small": 2, "paper": 2},
    batch={"small": 2, "paper": 2},
    points={"small": 256, "paper": 256},
    image_scale={"small": 1.0, "paper": 1.0},
    workers=0,
    overrides=None,  # so3pose.testing.TINY_MODEL
    eval_frames=2,
    latency=["--quick", "--repeats", "1"],
    budget_s={"render": 60, "train_small": 90, "train_paper": 120, "eval_small": 60,
              "eval_paper": 60, "latency": 240},
)  # fmt: skip
"""CI: the same stages at toy sizes (a tiny network of each name, 2 steps, 2 test images)."""


def settings(quick: bool) -> dict[str, Any]:
    s = dict(QUICK if quick else FULL)
    if s["overrides"] is None:
        from so3pose.testing import TINY_MODEL

        s["overrides"] = dict(TINY_MODEL)
    return s


# -- the stages (each runs in its own process: ``--child STAGE``) --------------------------------
def _spec(split: str, n: int, seed: int, s: dict[str, Any]):
    from so3pose.engine.demo import SplitSpec

    h, w = s["size"]
    return SplitSpec(split, n, seed, height=h, width=w, objects_per_image=s["objects_per_image"],
                     distance=s["distance"])  # fmt: skip


def _render_one(job: tuple[str, str, int, int, bool]) -> str:
    from so3pose.engine.demo import ensure_split

    folder, split, n, seed, quick = job
    ensure_split(Path(folder), _spec(split, n, seed, settings(quick)), progress=False)
    return folder


def train_dirs(out: Path, s: dict[str, Any]) -> list[Path]:
    return [out / "data" / f"train_{i:02d}" for i in range(s["train_sets"])]


def stage_render(out: Path, s: dict[str, Any], quick: bool) -> dict[str, Any]:
    """Training datasets in parallel processes (one BOP dataset each) and the test split."""
    from concurrent.futures import ProcessPoolExecutor

    jobs = [(str(d), "train", s["train_images"], 100 + i, quick)
            for i, d in enumerate(train_dirs(out, s))]  # fmt: skip
    jobs.append((str(out / "data" / "test"), "test", s["test_images"], 1, quick))
    workers = max(1, min(len(jobs), os.cpu_count() or 1))
    t0 = time.perf_counter()
    if workers == 1:
        for job in jobs:
            _render_one(job)
    else:
        with ProcessPoolExecutor(workers) as pool:
            list(pool.map(_render_one, jobs))
    n = s["train_sets"] * s["train_images"] + s["test_images"]
    return {"images": n, "size": list(s["size"]), "processes": workers,
            "seconds": time.perf_counter() - t0}  # fmt: skip


def _device(name: str):
    from so3pose.engine.distributed import resolve_device

    return resolve_device(name)


def stage_train(out: Path, s: dict[str, Any], model: str, device: str) -> dict[str, Any]:
    """``engine.train.train`` for ``s["steps"][model]`` steps; throughput from ``log.jsonl``."""
    import torch

    from so3pose.config import TrainConfig
    from so3pose.engine import RunPaths
    from so3pose.engine.train import train

    dev = _device(device)
    cfg = TrainConfig(
        data=[str(d) for d in train_dirs(out, s)],
        out=str(out / "runs" / model),
        model=model,
        model_overrides=dict(s["overrides"]),
        steps=s["steps"][model],
        batch_size=s["batch"][model],
        n_points=s["points"][model],
        image_scale=s["image_scale"][model],
        lr_schedule="cosine",
        device=device,
        workers=s["workers"],
        amp=True,
        ckpt_every=50,
    )
    t0 = time.perf_counter()
    train(cfg)
    seconds = time.perf_counter() - t0
    res = train_log_figures(RunPaths(Path(cfg.out)).log, cfg.batch_size)
    cuda = dev.type == "cuda"
    res.update(
        model=model,
        device=str(dev),
        batch_size=cfg.batch_size,
        n_points=cfg.resolved_n_points,
        amp=(str(torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16)
             if cuda else "off (CPU)"),  # as engine.train chooses it
        peak_cuda_mb=torch.cuda.max_memory_allocated(dev) / 2**20 if cuda else None,
        seconds=seconds,
    )  # fmt: skip
    return res


def train_log_figures(log: Path, batch_size: int) -> dict[str, Any]:
    """Steps, seconds per step after the first, samples/s, loss at the start and the end, and
    steps with non-finite gradients, from a run's ``log.jsonl`` (a partial log works too)."""
    recs = []
    if log.is_file():
        for line in log.read_text().splitlines():
            try:
                r = json.loads(line)
            except ValueError:
                continue
            if r.get("kind") == "train":
                recs.append(r)
    out: dict[str, Any] = {"steps": len(recs)}
    if len(recs) >= 2:
        dt = (recs[-1]["elapsed_s"] - recs[0]["elapsed_s"]) / (len(recs) - 1)
        out.update(s_per_step=dt, samples_per_s=batch_size / dt if dt > 0 else None)
    if recs:
        head, tail = recs[:10], recs[-10:]
        out["loss_first"] = sum(r["loss_total"] for r in head) / len(head)
        out["loss_last"] = sum(r["loss_total"] for r in tail) / len(tail)
        out["nonfinite_steps"] = sum(1 for r in recs if r.get("finite") is False)
    return out


def stage_eval(out: Path, s: dict[str, Any], model: str, device: str) -> dict[str, Any]:
    """``engine.evaluate.evaluate`` of the run's last checkpoint on the test split."""
    from so3pose.config import EvalConfig
    from so3pose.data import bop
    from so3pose.engine import RunPaths
    from so3pose.engine.evaluate import evaluate

    run = RunPaths(out / "runs" / model)
    if not run.last.is_file():
        raise RuntimeError(f"no checkpoint in {run.last} (did train_{model} fail?)")
    ev = out / "eval" / model
    cfg = EvalConfig(run=str(run.root), dataset=str(out / "data" / "test"), out=str(ev),
                     device=device, max_frames=s["eval_frames"], n_overlays=2)  # fmt: skip
    report = evaluate(cfg)
    times = [e.time for e in bop.read_results_csv(next(ev.glob("*.csv")))]
    return {
        "model": model,
        "frames": s["eval_frames"],
        "adds_auc": report["all"]["adds_auc"],
        "add_s_01d": report["all"]["add_s_01d"],
        "ms_per_image": 1e3 * sum(times) / len(times) if times else None,
        "step": _checkpoint_step(run.last),
    }


def _checkpoint_step(path: Path) -> int | None:
    import torch

    return torch.load(path, map_location="cpu", weights_only=True).get("step")


def stage_latency(out: Path, s: dict[str, Any], device: str) -> dict[str, Any]:
    """The latency table of ``benchmarks/run.py`` (torch backend) on ``device``."""
    raw = out / "latency.json"
    cmd = [sys.executable, str(BENCH_DIR / "run.py"), "--device", device, "--models", "small",
           "paper", "--skip", "train", "ratios", "--backends", "torch", "--json", str(raw),
           *s["latency"]]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True)
    (out / "latency.txt").write_text(res.stdout)
    if res.returncode != 0:
        raise RuntimeError(f"benchmarks/run.py exited {res.returncode}:\n{res.stderr[-3000:]}")
    rows = {}
    for r in json.loads(raw.read_text())["latency"]:
        rows[r["name"]] = {k: 1e3 * _median(v["wall"]) for k, v in r["times"].items()}
        rows[r["name"]]["peak_cuda_mb"] = r.get("peak_gpu_mb")
    return {"table": "latency.txt", "ms": rows}


def _median(v: list[float]) -> float:
    import statistics

    return statistics.median(v) if v else float("nan")


def run_child(stage: str, out: Path, device: str, quick: bool) -> dict[str, Any]:
    s = settings(quick)
    if stage == "render":
        return stage_render(out, s, quick)
    if stage.startswith("train_"):
        return stage_train(out, s, stage.removeprefix("train_"), device)
    if stage.startswith("eval_"):
        return stage_eval(out, s, stage.removeprefix("eval_"), device)
    if stage == "latency":
        return stage_latency(out, s, device)
    raise ValueError(stage)


# -- the parent: stages with budgets, the summary ------------------------------------------------
def environment(device: str) -> dict[str, Any]:
    """Versions and the device (imports torch here, in the parent, once)."""
    import platform

    import torch

    env: dict[str, Any] = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cpu_count": os.cpu_count(),
        "device": device,
        "cuda_available": torch.cuda.is_available(),
    }
    if torch.cuda.is_available():
        p = torch.cuda.get_device_properties(0)
        env.update(gpu=p.name, gpu_memory_gb=round(p.total_memory / 2**30, 1),
                   capability=f"{p.major}.{p.minor}", bf16=torch.cuda.is_bf16_supported(),
                   cuda=torch.version.cuda)  # fmt: skip
    return env


def _error_tail(text: str, n: int = 12) -> str:
    """The last ``n`` lines of a child's output, progress-bar redraws dropped."""
    lines = [ln.rstrip() for ln in text.replace("\r", "\n").splitlines()]
    lines = [ln for ln in lines if ln and "it/s]" not in ln and "s/it]" not in ln]
    return "\n".join(lines[-n:])


def _run_group(cmd: list[str], timeout: float) -> tuple[int | None, str, str]:
    """Run ``cmd`` in its own process group; on timeout kill the whole group (the stage's
    data-loading and benchmark processes too). Returns (exit code or None, stdout, stderr)."""
    import signal

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
        return proc.returncode, stdout, stderr
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        return None, stdout or "", f"timed out after {timeout:.0f} s\n{stderr or ''}"


def run_stage(stage: str, args: argparse.Namespace, budget: float) -> dict[str, Any]:
    """Run one stage in a child process within ``budget`` seconds; never raises."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", stage, "--out", str(args.out),
           "--device", args.device] + (["--quick"] if args.quick else [])  # fmt: skip
    log = Path(args.out) / f"{stage}.log"
    t0 = time.perf_counter()
    entry: dict[str, Any] = {"budget_s": budget}
    try:
        rc, stdout, stderr = _run_group(cmd, budget)
        log.write_text(stdout + "\n--- stderr ---\n" + stderr)
        if rc is None:
            entry.update(status="timeout", error=f"over its budget of {budget:.0f} s")
        elif rc == 0:
            entry.update(status="ok", result=json.loads(stdout.strip().splitlines()[-1]))
        else:
            entry.update(status="failed", error=_error_tail(stderr or stdout))
    except Exception as e:  # noqa: BLE001 - a broken stage must not stop the others
        entry.update(status="failed", error=f"{type(e).__name__}: {e}")
    entry["seconds"] = round(time.perf_counter() - t0, 1)
    if stage.startswith("train_") and entry["status"] != "ok":  # what the log has so far
        s = settings(args.quick)
        model = stage.removeprefix("train_")
        log_path = Path(args.out) / "runs" / model / "log.jsonl"
        entry["partial"] = train_log_figures(log_path, s["batch"][model])
    return entry


def _fmt(v: Any, spec: str = ".1f") -> str:
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    return format(v, spec) if isinstance(v, int | float) else str(v)


def markdown(summary: dict[str, Any]) -> str:
    """The summary as Markdown tables (what ``summary.md`` holds)."""
    env, st = summary["environment"], summary["stages"]
    lines = ["# so3pose GPU check", "", f"`{summary['command']}`", ""]
    lines.append(", ".join(f"{k} {v}" for k, v in env.items()))
    lines += ["", "| stage | status | seconds | budget s | note |", "|---|---|---|---|---|"]
    for name, e in st.items():
        note = (e.get("error") or "").splitlines()[-1:] or [""]
        lines.append(f"| {name} | {e['status']} | {_fmt(e.get('seconds'))} | "
                     f"{_fmt(e.get('budget_s'), '.0f')} | {note[0][:120]} |")  # fmt: skip
    lines += ["", "## Training (AMP on CUDA)", "",
              "| model | steps | batch | points | s/step | samples/s | loss first 10 -> last 10 "
              "| non-finite steps | peak CUDA MB | AMP |", "|---" * 10 + "|"]  # fmt: skip
    for m in ("small", "paper"):
        e = st.get(f"train_{m}", {})
        r = e.get("result") or e.get("partial") or {}
        lines.append(
            f"| {m} | {_fmt(r.get('steps'), 'd')} | {_fmt(r.get('batch_size'), 'd')} | "
            f"{_fmt(r.get('n_points'), 'd')} | {_fmt(r.get('s_per_step'), '.3f')} | "
            f"{_fmt(r.get('samples_per_s'))} | {_fmt(r.get('loss_first'), '.3f')} -> "
            f"{_fmt(r.get('loss_last'), '.3f')} | {_fmt(r.get('nonfinite_steps'), 'd')} | "
            f"{_fmt(r.get('peak_cuda_mb'), '.0f')} | {r.get('amp', '-')} |"
        )
    lines += ["", "## Evaluation (network alone, test split)", "",
              "| model | checkpoint step | frames | ADD-S AUC | ADD(-S)-0.1d | ms/image |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for m in ("small", "paper"):
        r = st.get(f"eval_{m}", {}).get("result") or {}
        lines.append(f"| {m} | {_fmt(r.get('step'), 'd')} | {_fmt(r.get('frames'), 'd')} | "
                     f"{_fmt(r.get('adds_auc'), '.2f')} | {_fmt(r.get('add_s_01d'), '.2f')} | "
                     f"{_fmt(r.get('ms_per_image'))} |")  # fmt: skip
    lines += ["", "## Latency (benchmarks/run.py, median ms)", ""]
    lat = (st.get("latency", {}).get("result") or {}).get("ms") or {}
    if lat:
        names = list(lat)
        keys = [k for k in next(iter(lat.values())) if k != "peak_cuda_mb"]
        lines += ["| stage | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for k in [*keys, "peak_cuda_mb"]:
            lines.append(f"| {k} | " + " | ".join(_fmt(lat[n].get(k)) for n in names) + " |")
    else:
        lines.append("not measured (see the stage table)")
    return "\n".join(lines) + "\n"


def write_summary(out: Path, summary: dict[str, Any]) -> None:
    for name, text in (("summary.json", json.dumps(summary, indent=1)),
                       ("summary.md", markdown(summary))):  # fmt: skip
        tmp = out / (name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, out / name)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, metavar="DIR", help="folder of the summary and runs")
    ap.add_argument("--device", default="cuda", choices=("cuda", "cpu"), help="default cuda")
    ap.add_argument("--quick", action="store_true", help="toy sizes (CI, with --device cpu)")
    ap.add_argument("--stages", nargs="+", default=list(STAGES), choices=STAGES, metavar="STAGE",
                    help=f"stages to run (default all: {' '.join(STAGES)})")  # fmt: skip
    ap.add_argument("--budget-scale", type=float, default=1.0, metavar="F",
                    help="multiply every stage's time budget by F")  # fmt: skip
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.child:
        res = run_child(args.child, out, args.device, args.quick)
        print(json.dumps(res))
        return 0
    if not args.budget_scale > 0:
        ap.error("--budget-scale must be positive")
    out.mkdir(parents=True, exist_ok=True)
    s = settings(args.quick)
    summary: dict[str, Any] = {
        "command": " ".join(["python benchmarks/gpu_check.py", *sys.argv[1:]]),
        "environment": environment(args.device),
        "stages": {},
    }
    if args.device == "cuda" and not summary["environment"]["cuda_available"]:
        print("gpu_check: --device cuda but no CUDA device is available", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    for stage in args.stages:
        budget = s["budget_s"][stage] * args.budget_scale
        print(f"[gpu_check] {stage} (budget {budget:.0f} s) ...", flush=True)
        entry = run_stage(stage, args, budget)
        summary["stages"][stage] = entry
        summary["total_s"] = round(time.perf_counter() - t0, 1)
        write_summary(out, summary)
        print(f"[gpu_check] {stage}: {entry['status']} in {entry['seconds']:.0f} s"
              + (f"\n{entry['error']}" if entry.get("error") else ""), flush=True)  # fmt: skip
    print(markdown(summary))
    print(f"summary: {out / 'summary.json'}, {out / 'summary.md'}")
    ok = all(e["status"] == "ok" for e in summary["stages"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
