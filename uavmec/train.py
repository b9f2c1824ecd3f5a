"""`uavmec train`: train the learned coverage planner offline, or evaluate a model (`--eval`).

Training flies the path layer of the engine (twin.world: moves, arrivals, coverage, freshness; the
resource allocator changes no urgency and is skipped), episode after episode over the given fleet
sizes and seeds, with one central learner (cloud.coverage_learner) shared by every UAV. Then it
validates: the trained net and the untrained one (a zero correction: the prior alone) fly greedily on
validation seeds, apart from the training and evaluation seeds, and the better is kept, so a training
run never ships a planner worse than its prior. It writes the model file, a learning curve (PNG and
CSV) and prints where they went and what validation chose.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from agents.pilot import agent_streams
from cloud.coverage_learner import CoverageLearner, CoverageTraining
from core.config import Scenario
from core.coverage import COARSE_CELL_M, Scored, ScoringNet, coordinated_actions, learned_actions, sole_removal
from core.kinematics import waypoints
from core.streams import Stream, rng, torch_seed
from twin import world as w
from uavmec.planner_model import load_planner, save_planner


@dataclass(frozen=True)
class TrainOptions:
    uavs: tuple[int, ...] = (6, 9)
    seeds: tuple[int, ...] = (100, 101, 102, 103)
    """training worlds; keep them apart from evaluation seeds (docs/planner.md evaluates on 0-4)."""
    episode_slots: int = 3000
    steps: int = 8000
    """path steps in all (one gradient step each once the replay is warm)."""
    init_seed: int = 0
    progress: bool = True
    validation_seeds: tuple[int, ...] = (104, 105)
    """worlds on which the trained net must beat the untrained one to be kept (disjoint from the training
    seeds and from the evaluation seeds 0-4 and development seeds 200-202 of docs/planner.md); () keeps it."""
    validation_slots: int = 3000


def parse_ints(text: str, what: str = "") -> tuple[int, ...]:
    """'6,9' or '100-103' or '1,4-6' -> a tuple of ints; ValueError naming `what` (an option) otherwise."""
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part[1:]:
                a, b = part.split("-", 1)
                out += list(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        out = []
    if not out:
        raise ValueError(f"{what + ' ' if what else ''}{text!r} is not a list of integers (e.g. 6,9 or 100-103)")
    return tuple(out)


class PathWorld:
    """One episode of the path layer: positions, sensors and coverage, no queues or allocation."""

    def __init__(self, scn: Scenario) -> None:
        self.scn = scn
        self.static, self.state, self.streams = w.make_world(scn)
        self.agents = [agent_streams(scn.seed, i) for i in range(scn.fleet.count)]
        self.prev_xy: NDArray[np.float64] | None = None
        self.urgency: list[float] = []

    def square(self) -> NDArray[np.float64]:
        return w.square_sums(self.static, self.state, self.state.uav_xy)

    def coarse(self) -> NDArray[np.float64]:
        return w.urgency_grid(self.static, self.state, COARSE_CELL_M)

    def scored(self, net: ScoringNet, epsilon: float = 0.0, streams: list[np.random.Generator] | None = None
               ) -> Scored:
        """The learned planner's scores and choices for every UAV here, exploring with `streams` (default:
        each agent's own exploration stream, as the agents fly it)."""
        ids = np.arange(self.scn.fleet.count)
        return learned_actions(net, self.square(), self.state.uav_xy, self.prev_xy, ids, self.coarse(), self.scn,
                               epsilon, [a.exploration for a in self.agents] if streams is None else streams)

    def fly(self, actions: NDArray[np.int64]) -> NDArray[np.float64]:
        """Move and run one path step's slots; the step's difference rewards (K,)."""
        scn = self.scn
        self.prev_xy = self.state.uav_xy.copy()
        self.state = w.move_uavs(self.static, self.state,
                                 waypoints(self.state.uav_xy, actions, scn.fleet.step_m, scn.area), self.streams)
        phi0 = self.state.sensors.staleness
        n = scn.fleet.slots_per_step
        for _ in range(n):
            out = w.run_slot(self.static, self.state, self.streams)
            self.state = out.state
            self.urgency.append(out.urgency)
        f, cov = self.static.field, self.state.coverage
        return sole_removal(f.x_m, f.y_m, cov.sensor, cov.uav, phi0, self.state.sensors.staleness, n,
                            self.state.uav_xy, scn.fleet.coverage_radius_m, scn.fleet.count)


def train(base: Scenario, opts: TrainOptions, cfg: CoverageTraining | None = None,
          log: Any = None) -> tuple[ScoringNet, ScoringNet, list[dict[str, float]]]:
    """Train from the prior (a zero correction); returns the acting net, the untrained one it started from
    and one curve row per episode."""
    learner = CoverageLearner(cfg, init_seed=torch_seed(opts.init_seed, Stream.LEARNER_INIT),
                              rng=rng(opts.init_seed, Stream.LEARNER_SAMPLING))
    net = untrained = learner.scoring_net()
    explore = rng(opts.init_seed, Stream.EXPLORATION)
    curve: list[dict[str, float]] = []
    bar = tqdm(total=opts.steps, disable=not opts.progress, unit="step", desc="train learned")
    step = episode = 0
    t0 = time.perf_counter()
    while step < opts.steps:
        k = opts.uavs[episode % len(opts.uavs)]
        seed = opts.seeds[(episode // len(opts.uavs)) % len(opts.seeds)]
        world = PathWorld(base.with_(fleet={"count": k}, seed=seed))
        learner.end_episode()
        streams = [explore] * k
        scored = world.scored(net, learner.cfg.epsilon(step), streams)
        losses: list[float] = []
        while len(world.urgency) < opts.episode_slots and step < opts.steps:
            reward = world.fly(scored.actions)
            nxt = world.scored(net, learner.cfg.epsilon(step + 1), streams)
            learner.observe(scored.features, scored.actions, reward, nxt.features)
            loss = learner.train_step()
            if loss is not None:
                losses.append(loss)
                net = learner.scoring_net()
            scored = nxt
            step += 1
            bar.update(1)
            if step % 20 == 0:
                bar.set_postfix(K=k, seed=seed, urgency=f"{world.urgency[-1]:.1f}")
        u = np.asarray(world.urgency)
        curve.append({"episode": episode, "uavs": k, "seed": seed, "path_steps": step, "slots": len(u),
                      "mean_urgency": float(u.mean()), "last_decile_urgency": float(u[-max(1, len(u) // 10):].mean()),
                      "mean_loss": float(np.mean(losses)) if losses else float("nan"),
                      "wall_s": time.perf_counter() - t0})
        if log is not None:
            log(curve[-1])
        episode += 1
    bar.close()
    return net, untrained, curve


def validate(base: Scenario, nets: dict[str, ScoringNet], uavs: tuple[int, ...], seeds: tuple[int, ...],
             slots: int) -> dict[str, float]:
    """Each net's geometric mean, over fleet sizes and seeds, of a greedy path-layer run's mean urgency
    (every run on the same worlds: the nets' difference, not the worlds')."""
    return {name: float(np.exp(np.mean([np.log(fly(base, k, s, slots, "learned", net).mean())
                                        for k in uavs for s in seeds])))
            for name, net in nets.items()}


def fly(base: Scenario, k: int, seed: int, slots: int, policy: str,
        net: ScoringNet | None = None) -> NDArray[np.float64]:
    """Urgency per slot of a greedy (no exploration) path-layer run of the learned planner (`net`), its
    prior alone ("prior") or a rule (the same numbers a full engine run gives: path planning never reads
    queues or allocations)."""
    from agents.planners import greedy_actions, random_actions

    if policy == "prior":  # the learned planner's hand-written prior alone: a zero correction
        policy, net = "learned", ScoringNet.zeros()
    world = PathWorld(base.with_(fleet={"count": k}, seed=seed))
    ids = np.arange(k)
    while len(world.urgency) < slots:
        xy = world.state.uav_xy
        if policy == "learned":
            assert net is not None
            acts = world.scored(net).actions
        elif policy == "coordinated":
            acts = coordinated_actions(world.square(), xy, world.scn, [a.policy for a in world.agents])
        elif policy == "random":
            acts = random_actions([a.policy for a in world.agents])
        else:
            acts = greedy_actions(world.square(), xy, xy, ids, world.scn, [a.policy for a in world.agents])
        world.fly(acts)
    return np.asarray(world.urgency[:slots])


def write_curve(curve: list[dict[str, float]], out: Path) -> tuple[Path, Path]:
    """The learning curve as CSV and PNG next to the model (`<model>.curve.csv/.png`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    csv_path, png_path = out.with_suffix(".curve.csv"), out.with_suffix(".curve.png")
    with open(csv_path, "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(curve[0]) if curve else ["episode"])
        wr.writeheader()
        wr.writerows(curve)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    full = max((int(c["slots"]) for c in curve), default=0)
    for k in sorted({int(c["uavs"]) for c in curve}):
        # a cut-off last episode is shorter (and less stale): leave it out of the picture
        rows = [c for c in curve if int(c["uavs"]) == k and int(c["slots"]) == full]
        ax.plot([c["path_steps"] for c in rows], [c["mean_urgency"] for c in rows], marker="o", label=f"K={k}")
    ax.set_xlabel("path steps trained")
    ax.set_ylabel("episode mean urgency (while exploring)")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path)
    plt.close(fig)
    return csv_path, png_path


def ci95(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of a 95 % t-interval."""
    from scipy import stats

    v = np.asarray(values, dtype=np.float64)
    if v.size < 2:
        return float(v.mean()), float("nan")
    return float(v.mean()), float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size))


RULES = ("greedy", "coordinated", "prior")
"""the hand-written rules a learned planner is measured against; "prior" is its own prior alone (zero correction)."""


def evaluate(base: Scenario, net: ScoringNet, uavs: tuple[int, ...], seeds: tuple[int, ...], slots: int,
             progress: bool = True) -> dict[int, dict[str, tuple[float, float]]]:
    """Mean urgency (mean, 95 % CI) of every rule in RULES and of the learned net per K over the seeds."""
    out: dict[int, dict[str, tuple[float, float]]] = {}
    jobs = [(k, p) for k in uavs for p in (*RULES, "learned")]
    for k, policy in tqdm(jobs, disable=not progress, desc="evaluate", unit="policy"):
        out.setdefault(k, {})[policy] = ci95([float(fly(base, k, s, slots, policy, net).mean()) for s in seeds])
    return out


def versus_best_rule(learned: tuple[float, float], rule: tuple[float, float], name: str) -> str:
    """The learned planner against the best rule (means and 95 % CI half-widths): by how much, and
    whether the CIs are apart."""
    gain = 100 * (1 - learned[0] / rule[0])
    spread = learned[1] + rule[1]
    cis = ("no CIs (one seed)" if not np.isfinite(spread)
           else f"CIs {'apart' if abs(learned[0] - rule[0]) > spread else 'overlap'}")
    return (f"Learned vs the best hand-written rule ({name}): {abs(gain):.1f} % {'lower' if gain >= 0 else 'higher'} "
            f"mean urgency, {cis} (target: >= 15 % lower, CIs apart).")


def cmd_train(base: Scenario, args: Any) -> int:
    if args.eval:
        net, _ = load_planner(args.load_model)
        seeds = parse_ints(args.eval_seeds, "--eval-seeds")
        res = evaluate(base, net, parse_ints(args.uavs, "--uavs"), seeds, args.eval_slots, progress=not args.quiet)
        for k, row in res.items():
            cells = "  ".join(f"{p} {m:.1f} ± {h:.1f}" for p, (m, h) in row.items())
            best = min(RULES, key=lambda p: row[p][0])
            print(f"K={k}, seeds {args.eval_seeds}, {args.eval_slots} slots: {cells}. "
                  f"{versus_best_rule(row['learned'], row[best], best)}")
        return 0
    validation = (() if args.validation_seeds.strip().lower() == "none"
                  else parse_ints(args.validation_seeds, "--validation-seeds"))
    opts = TrainOptions(uavs=parse_ints(args.uavs, "--uavs"), seeds=parse_ints(args.seeds, "--seeds"),
                        episode_slots=args.episode_slots,
                        steps=args.steps, init_seed=args.init_seed, progress=not args.quiet,
                        validation_seeds=validation, validation_slots=args.validation_slots)
    from uavmec.preflight import require_writable

    require_writable("--out", args.out)  # before training, not after minutes of it
    t0, c0 = time.perf_counter(), time.process_time()
    net, untrained, curve = train(base, opts)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    meta: dict[str, Any] = {
        "trained_by": f"uavmec train --uavs {args.uavs} --seeds {args.seeds} --episode-slots {args.episode_slots} "
                      f"--steps {args.steps} --init-seed {args.init_seed} --validation-seeds {args.validation_seeds} "
                      f"--validation-slots {args.validation_slots}",
        "train_wall_s": round(wall, 1), "train_cpu_s": round(cpu, 1), "path_steps": opts.steps}
    kept = "trained"
    if opts.validation_seeds:
        scores = validate(base, {"trained": net, "untrained": untrained}, opts.uavs, opts.validation_seeds,
                          opts.validation_slots)
        if scores["untrained"] < scores["trained"]:  # a tie keeps the trained net
            net, kept = untrained, "untrained"
        meta["validation"] = {"seeds": list(opts.validation_seeds), "slots": opts.validation_slots,
                              "geometric_mean_urgency": {k: round(v, 3) for k, v in scores.items()}, "kept": kept}
        print(f"validation (seeds {','.join(map(str, opts.validation_seeds))}, {opts.validation_slots} slots, K = "
              f"{','.join(map(str, opts.uavs))}): trained {scores['trained']:.2f}, untrained (zero correction: the "
              f"prior alone) {scores['untrained']:.2f} geometric mean urgency; keeping the {kept} net")
    save_planner(net, args.out, meta)
    csv_path, png_path = write_curve(curve, args.out)
    print(f"trained {opts.steps} path steps in {wall:.0f} s ({cpu:.0f} s of CPU) -> {args.out} "
          f"({args.out.stat().st_size} bytes, the {kept} net), curve {png_path}, {csv_path}")
    return 0
