"""The defaults quoted in README.md and docs/*.md are the code's: each number is parsed out of
the prose and compared with the dataclass field, constant or CLI default it names."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from nsp_env.cli import build_parser
from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.physics.parameters import SOCIAL_FORCE_PRESETS
from nsp_env.scenes import load_scene
from nsp_env.scenes.builtin import BUILTIN_AGENT_RADIUS_PX, BUILTIN_METRES_PER_PIXEL
from nsp_env.scenes.custom import DEFAULT_AGENT_RADIUS_M, DEFAULT_AGENT_RADIUS_SDD_M
from nsp_env.scenes.eth_ucy import ETH_UCY_AGENT_RADIUS_M
from nsp_env.scenes.sdd import SDD_AGENT_RADIUS_PX

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
SCENES_MD = (ROOT / "docs" / "scenes.md").read_text()
GOALS_MD = (ROOT / "docs" / "goals.md").read_text()


def quoted(pattern: str, text: str) -> tuple[float, ...]:
    """The numbers captured by ``pattern`` (one match required, prose may wrap lines)."""
    flat = re.sub(r"\s+", " ", text)
    matches = re.findall(pattern, flat)
    assert len(matches) == 1, f"expected one match of {pattern!r}, found {len(matches)}"
    found = matches[0] if isinstance(matches[0], tuple) else (matches[0],)
    return tuple(float(x) for x in found)


def subcommand_defaults(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def test_readme_contact_radii() -> None:
    sdd_px, eth_m, builtin_m, builtin_px = quoted(
        r"Contact radius: ([\d.]+) px on SDD scenes and ([\d.]+) m on ETH/UCY \(the paper's\), "
        r"([\d.]+) m \(([\d.]+) px\) on the built-in scenes",
        README,
    )
    assert sdd_px == SDD_AGENT_RADIUS_PX and eth_m == ETH_UCY_AGENT_RADIUS_M
    assert builtin_px == BUILTIN_AGENT_RADIUS_PX
    assert builtin_m == pytest.approx(BUILTIN_AGENT_RADIUS_PX * BUILTIN_METRES_PER_PIXEL)
    assert load_scene("plaza").agent_radius_px == BUILTIN_AGENT_RADIUS_PX


def test_scenes_md_builtin_radius_and_custom_defaults() -> None:
    mpp, px, m = quoted(
        r"All use ([\d.]+) m/px, a ([\d.]+) px \(([\d.]+) m\) agent radius", SCENES_MD
    )
    assert (mpp, px) == (BUILTIN_METRES_PER_PIXEL, BUILTIN_AGENT_RADIUS_PX)
    assert m == pytest.approx(px * mpp)
    for name in ("plaza", "corridor", "crossing"):
        scene = load_scene(name)
        assert scene.agent_radius_px == px and scene.metres_per_pixel == mpp
    sdd_m, other_m = quoted(
        r"agent disc radius; default ([\d.]+) m \(at `metres_per_pixel`\) with the `sdd` set, "
        r"else ([\d.]+) m",
        SCENES_MD,
    )
    assert (sdd_m, other_m) == (DEFAULT_AGENT_RADIUS_SDD_M, DEFAULT_AGENT_RADIUS_M)


def test_readme_time_step_and_speed_limit() -> None:
    config = CrowdConfig()
    (dt,) = quoted(r"integrated with semi-implicit Euler at `dt = ([\d.]+) s`", README)
    assert dt == config.dt
    (limit,) = quoted(r"under `max_speed_mps` \(([\d.]+) m/s by default", README)
    assert limit == config.max_desired_speed_mps


def test_readme_batched_snippet_names_the_simulator_default() -> None:
    tau, k_nj, k_env = quoted(
        r"`CrowdSimulator` on its own runs the hand-tuned social force \(`sf25`: "
        r"`tau = ([\d.]+) s`, `k_nj = ([\d.]+)`, `k_env = ([\d.]+)`\)",
        README,
    )
    sf25 = SOCIAL_FORCE_PRESETS["sf25"]
    assert (tau, k_nj, k_env) == (sf25.tau, sf25.k_pair, sf25.k_env)
    sim = CrowdSimulator(load_scene("crossing"), CrowdConfig(n_agents=2))
    assert sim.crowd_model is sf25


def test_demo_defaults_in_readme_and_help() -> None:
    demo = subcommand_defaults("demo")
    defaults = {a.dest: a for a in demo._actions}
    (agents,) = quoted(r"Run the demo \((\d+) pedestrians on the built-in `plaza` scene", README)
    assert agents == defaults["agents"].default and defaults["scene"].default == "plaza"
    steps, seconds = quoted(r"default (\d+) = (\d+) s\)", defaults["steps"].help)
    assert steps == defaults["steps"].default
    assert seconds == pytest.approx(steps * CrowdConfig().dt)
    assert "sdd/<video>" in defaults["scene"].help and "YAML" in defaults["scene"].help


def test_goal_seed_default_is_the_cards_seed() -> None:
    from nsp_env.goals.training import VALIDATION_SEED

    evaluate = subcommand_defaults("evaluate")
    (seed_action,) = [a for a in evaluate._actions if a.dest == "goal_seed"]
    (documented,) = quoted(r"`--goal-seed`, default (\d+)", GOALS_MD)
    assert seed_action.default == documented == VALIDATION_SEED
    (readme,) = quoted(r"--goals sampler # NSP with our 20 goals \(--goal-seed (\d+)\)", README)
    assert readme == VALIDATION_SEED


def test_ci_runs_the_readme_commands_verbatim() -> None:
    """.ci/run follows the README: its test command and every line of the RLlib recipe."""
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    blocks = re.findall(r"```bash\n(.*?)```", README, flags=re.S)
    tests = next(b for b in blocks if "python -m pytest -q\n" in b).strip()
    rllib = next(b for b in blocks if ".venv-rllib" in b).strip().splitlines()
    assert tests in ci
    start = ci.index(rllib[0])
    assert ci[start : start + len(rllib)] == rllib
    # From inside a virtualenv: one is created and activated before the README's commands.
    assert ci.index('. "$ci/venv/bin/activate"') < ci.index(tests) < start
