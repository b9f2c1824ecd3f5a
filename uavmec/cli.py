"""`uavmec` command line: thin shells over the library (DESIGN.md §4.6)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from uavmec.config import ConfigError, Scenario, load_scenario


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """The arguments `uavmec sim` and `uavmec up` share (the scenario and the run)."""
    p.add_argument("--config", type=Path, help="scenario TOML file (defaults: the paper's scenario)")
    p.add_argument("--uavs", type=int, help="K, number of UAVs (default 9)")
    p.add_argument("--slots", type=int, default=10_000, help="system slots to run (default 10000)")
    p.add_argument("--sight", type=int, choices=(2, 3), help="observation cell side: 2 (M=168) or 3 (M=252)")
    p.add_argument("--policy", choices=("dqn", "random", "greedy", "hover"), default="dqn")
    p.add_argument("--alloc", choices=("lyapunov", "even", "edge", "offload", "maxload"), default="lyapunov")
    p.add_argument("--V", type=float, help="Lyapunov penalty weight V, bits^2/W (default 6e9)")
    p.add_argument("--gamma", type=float, help="DQN discount g_disc (default 0.8)")
    p.add_argument("--seed", type=int, help="root seed (default 0)")
    p.add_argument("--out", type=Path, default=Path("runs/latest"), help="output directory")
    p.add_argument("--load-model", type=Path, help="DQN checkpoint to start from (or evaluate with --eval)")
    p.add_argument("--save-model", type=Path, help="write the DQN checkpoint here at the end")
    p.add_argument("--eval", action="store_true", help="with --load-model: act greedily, no learning")
    p.add_argument("--no-alpha-balance", action="store_true", help="alpha = 1/sqrt(t) (the paper's ablation)")
    p.add_argument("--no-pictures", action="store_true", help="skip the PNG pictures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario file (or defaults) with the command-line overrides applied, validated."""
    scn = load_scenario(args.config) if args.config else Scenario()
    over: dict[str, dict[str, object]] = {}
    if args.uavs is not None:
        over.setdefault("fleet", {})["count"] = args.uavs
    if args.sight is not None:
        over.setdefault("learning", {})["sight_m"] = args.sight
    if args.gamma is not None:
        over.setdefault("learning", {})["discount"] = args.gamma
    if args.no_alpha_balance:
        over.setdefault("learning", {})["alpha_balance"] = False
    if args.V is not None:
        over.setdefault("lyapunov", {})["V"] = args.V
    scn = scn.with_(**over)
    if args.seed is not None:
        scn = scn.with_(seed=args.seed)
    return scn


def cmd_sim(args: argparse.Namespace) -> int:
    from uavmec.simulate import simulate

    summary = simulate(scenario_from_args(args), args)
    print(f"{summary['slots']} slots in {summary['wall_s']:.1f} s ({summary['slots_per_s']:.0f} slots/s): "
          f"mean urgency {summary['mean_urgency']:.2f}, mean queue {summary['mean_queue_bits']:.4g} bits, "
          f"mean power {summary['mean_power_w']:.2f} W -> {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="uavmec", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("sim", help="run the whole model in this process (fast, deterministic)")
    add_scenario_args(sim)
    sim.set_defaults(func=cmd_sim)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except (ConfigError, ValueError, FileNotFoundError) as err:
        print(f"uavmec: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uavmec: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
