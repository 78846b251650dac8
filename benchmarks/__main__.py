"""nsp-env's benchmark suite: one run, one table, one JSON file.

    python -m benchmarks                  # everything (about 10 minutes on 2 cores)
    python -m benchmarks --quick          # N <= 1000, B <= 8, no training (a few minutes)
    python -m benchmarks --sections step peers --json runs/bench.json

Sections
    step      median ms per 0.4 s step: NSP (trained networks) and fixed social-force
              parameters (sf25), physics alone and the full simulator step (+ walls, pymunk
              contacts, ledger), for N = 50 ... 5000 (B = 1) and B = 8, 32, 64 (N = 200), each
              in a fresh process with its peak resident memory.
    peers     PySocialForce and JuPedSim's social force model on the same scenario (the
              hall of `benchmarks.scenario`), when installed, as ratios to our
              fixed-parameter physics step.
    training  seconds per epoch of training stages 1 and 2 on SDD (needs the data).
    envs      env-steps/s of the RL edges (CrowdNav: single env, vector env at B = 8, 32,
              64, 128, the SB3 VecEnv adapter at B = 64, the multi-agent tensor env at
              B = 32 x 4 learned agents), sf25 and NSP backgrounds, corridor
              with 20 background pedestrians (`benchmarks.env_steps`).

All times are float32 on CPU with ``--threads`` torch threads (2 by default, the machine's
cores); medians over at least 10 calls and 1 s.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import torch

from benchmarks import crowd_step, env_steps, floor, peers, training
from benchmarks.timing import run_isolated

FULL_AGENTS = (50, 100, 200, 500, 1000, 5000)
FULL_ENVS = (8, 32, 64)
VECTOR_ENVS = (8, 32, 64, 128)


def env_rows(envs, models, threads: int) -> list[dict]:
    """One row per (API, background model, B), each in a fresh process."""
    configs = [("single", m, 1) for m in models]
    configs += [("vector", m, b) for m in models for b in envs]
    configs += [("sb3", m, 64 if 64 in envs else max(envs)) for m in models]
    configs += [("tensor", m, 32 if 32 in envs else max(envs)) for m in models]
    rows = []
    for api, model, b in configs:
        row = run_isolated(env_steps.measure_env_steps, threads, api=api, model=model, n_envs=b)
        row.setdefault("api", api)
        row.setdefault("model", model)
        row.setdefault("B", b)
        print(_env_line(row), flush=True)
        rows.append(row)
    return rows


def _env_line(row: dict) -> str:
    if "error" in row:
        return f"| {row['api']:<6} | {row['model']:>5} | {row['B']:>3} | {row['error']}"
    return (
        f"| {row['api']:<6} | {row['model']:>5} | {row['B']:>3} |"
        f" {row['env_steps_per_s']:>11.1f} | {row['ms_per_step']:>9.2f} |"
    )


ENV_HEADER = (
    "| API    | model |   B | env-steps/s |  ms/step |\n"
    "|--------|-------|-----|-------------|----------|"
)


def step_rows(agents, envs, models, threads: int, peak_gflops: float) -> list[dict]:
    """One row per (model, N, B): B = 1 for every N, then every B at N = 200; each with its
    arithmetic floor at ``peak_gflops`` and its times as multiples of it."""
    configs = [(m, n, 1) for m in models for n in agents]
    configs += [(m, 200, b) for m in models for b in envs]
    rows = []
    for model, n, b in configs:
        row = run_isolated(crowd_step.measure_step, threads, model=model, n_agents=n, n_envs=b)
        add_floor(row, peak_gflops)
        print(_step_line(row), flush=True)
        rows.append(row)
    return rows


def add_floor(row: dict, peak_gflops: float) -> None:
    """``floor_ms`` (ordinary step), ``floor_mean_ms`` (with the warm-up) and the physics,
    simulator and mean times over them (``x_floor_*``); absent for models without networks."""
    if not row.get("network_macs"):
        return
    row["floor_ms"] = round(floor.floor_ms(row["network_macs"], peak_gflops), 3)
    row["floor_mean_ms"] = round(floor.floor_ms(row["network_macs_mean"], peak_gflops), 3)
    row["x_floor_physics"] = round(row["physics_ms"] / row["floor_ms"], 2)
    row["x_floor_simulator"] = round(row["simulator_ms"] / row["floor_ms"], 2)
    row["x_floor_mean"] = round(row["simulator_mean_ms"] / row["floor_mean_ms"], 2)


def _step_line(row: dict) -> str:
    if "error" in row:
        return f"| {row['model']:>5} | {row['n_agents']:>5} | {row['n_envs']:>3} | {row['error']}"
    if "floor_ms" in row:
        ratios = (
            f" {row['floor_ms']:>8.3f} | {row['x_floor_physics']:>6.2f} |"
            f" {row['x_floor_simulator']:>6.2f} | {row['x_floor_mean']:>6.2f} |"
        )
    else:  # no networks: no floor
        ratios = f" {'-':>8} | {'-':>6} | {'-':>6} | {'-':>6} |"
    return (
        f"| {row['model']:>8} | {row['N']:>5} | {row['B']:>3} | {row['physics_ms']:>10.3f} |"
        f" {row['simulator_ms']:>12.3f} | {row['simulator_mean_ms']:>9.3f} |{ratios}"
        f" {row['pairs_per_agent']:>5.2f} | {row['peak_rss_mb']:>8.0f} |"
    )


STEP_HEADER = (
    "|    model |     N |   B | physics ms | simulator ms |   mean ms | floor ms |"
    " x phys |  x sim | x mean |     K |  peak MB |\n"
    "|----------|-------|-----|------------|--------------|-----------|----------|"
    "--------|--------|--------|-------|----------|"
)


def peer_rows(agents, ours: dict[int, float], threads: int) -> list[dict]:
    """PySocialForce and JuPedSim rows with the ratio peer time / our fixed-parameter step."""
    rows = []
    for name, fn in (
        ("pysocialforce", peers.pysocialforce_step),
        ("jupedsim", peers.jupedsim_step),
    ):
        if not peers.available(name):
            print(f"| {name} not installed (pip install {name}): skipped |")
            continue
        for n in agents:
            for walls in (False, True):
                row = run_isolated(fn, threads, n_agents=n, walls=walls)
                if n in ours and "ms_per_0.4s" in row:
                    row["ratio_to_nsp_env_sf25"] = round(row["ms_per_0.4s"] / ours[n], 1)
                print(_peer_line(row), flush=True)
                rows.append(row)
    return rows


def _peer_line(row: dict) -> str:
    if "error" in row:
        return f"| {row.get('peer', '?')} | {row.get('n_agents')} | {row['error']} |"
    ratio = row.get("ratio_to_nsp_env_sf25", float("nan"))
    return (
        f"| {row['peer']:<13} | {row['N']:>5} | {'yes' if row['walls'] else 'no':>5} |"
        f" {row['ms_per_0.4s']:>13.3f} | {ratio:>12.1f} |"
    )


PEER_HEADER = (
    "| peer          |     N | walls | ms per 0.4 s | x nsp-env sf25 |\n"
    "|---------------|-------|-------|--------------|----------------|"
)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else `platform.processor`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=("step", "peers", "training", "envs"),
        default=["step", "peers", "training", "envs"],
    )
    parser.add_argument("--agents", type=int, nargs="+", default=None, help="N values (B = 1)")
    parser.add_argument("--envs", type=int, nargs="+", default=None, help="B values (N = 200)")
    parser.add_argument(
        "--models",
        nargs="+",
        default=["nsp", "nsp-bf16", "sf25"],
        help="crowd models; nsp-bf16 = NSP with bfloat16 matrix products (opt-in)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="N <= 1000, B <= 8, no training")
    parser.add_argument(
        "--data", default=None, help="dataset root (default: NSP_DATA / ../shared/data)"
    )
    parser.add_argument("--json", type=Path, default=None, help="write every row here")
    args = parser.parse_args(argv)
    agents = args.agents or ([50, 200, 1000] if args.quick else list(FULL_AGENTS))
    envs = args.envs or ([8] if args.quick else list(FULL_ENVS))
    sections = [s for s in args.sections if not (args.quick and s == "training")]
    torch.set_num_threads(args.threads)
    cpu = cpu_model()
    capability = torch.backends.cpu.get_cpu_capability()
    report: dict = {
        "torch": torch.__version__,
        "python": platform.python_version(),
        "threads": args.threads,
        "machine": platform.machine(),
        # Results depend on the host: the same 2-core guest has been an Intel CPU with AMX
        # and an AMD one with AVX2 only, 2-2.4x apart (docs/performance.md).
        "cpu": cpu,
        "cpu_capability": capability,
    }
    print(f"torch {torch.__version__}, {args.threads} threads, float32, {cpu} ({capability})")
    if "step" in sections:
        # The floor is measured here, in this run, with the threads the rows use.
        peak = floor.matmul_peak_gflops()
        report["matmul"] = peak
        print(
            f"host: {cpu} ({capability}), {args.threads} threads, torch {torch.__version__}; "
            f"float32 matmul peak {peak['peak_gflops']:.1f} GFLOP/s (LSTM gate product "
            f"{peak['gates_gflops']:.1f}, 1024^3 {peak['square_gflops']:.1f})"
        )
        print(
            "\nStep time, benchmark hall (200 agents per 1000 x 1000 px), median ms per 0.4 s "
            "step; K = real neighbour pairs per agent; the mean includes NSP's LSTM warm-up "
            "(7 LSTM steps per 12-step window, fed over its last 7 steps). floor = the "
            "networks' multiply-adds at the matmul peak above "
            "(x phys, x sim: physics and simulator medians over it; x mean: the mean over the "
            "floor with the warm-up's LSTM steps)\n"
        )
        print(STEP_HEADER)
        report["step"] = step_rows(agents, envs, args.models, args.threads, peak["peak_gflops"])
    if "peers" in sections:
        ours = {
            r["N"]: r["physics_ms"]
            for r in report.get("step", [])
            if r.get("model") == "sf25" and r.get("B") == 1 and "physics_ms" in r
        }
        print("\nPeers on the same scenario (the hall with its pillars, ms per simulated 0.4 s)\n")
        print(PEER_HEADER)
        report["peers"] = peer_rows([n for n in agents if n <= 500], ours, args.threads)
    if "training" in sections:
        print("\nTraining throughput, NSP SDD train split, one epoch per stage\n")
        try:
            rows = training.epoch_times(args.data)
        except FileNotFoundError as error:
            print(f"skipped: {error}")
            rows = []
        for row in rows:
            print(
                f"| {row['stage']:<9} | {row['seconds_per_epoch']:>6.1f} s/epoch |"
                f" {row['windows_per_second']:>8.1f} windows/s |"
                f" {row['agents_per_second']:>8.1f} agents/s |"
            )
        report["training"] = rows
    if "envs" in sections:
        print(
            "\nRL edges, CrowdNav on corridor with 20 background pedestrians, random actions, "
            "autoreset inside the timed loop\n"
        )
        print(ENV_HEADER)
        env_models = [m for m in args.models if m in ("sf25", "nsp")] or ["sf25"]
        report["envs"] = env_rows(
            [8] if args.quick else list(VECTOR_ENVS),
            ["sf25"] if args.quick else env_models,
            args.threads,
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
