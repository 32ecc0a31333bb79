"""Agent comparison benchmark: how often is `competency.compare`'s choice truly the best agent?

On CartPole (``--variant``) with three agents, the LQR, the MPC planner and a deliberately
weak one (the LQR's gain scaled by ``--weak``), over B starts (the evaluation's instances of
seed 0): each agent's P(success) is forecast by the default RVAE (trained at ``--preset``'s
sizes in a stage store) with the same seeds, and each agent runs R real re-runs from every
start (`competency.evaluate.ground_truth`, the same instances for every agent). Against the
re-run success rates it reports, per rule for choosing an agent:

- how often the chosen agent is truly a best one (its re-run rate the highest, ties counted
  as best);
- the regret: the mean over starts of the best re-run rate minus the chosen agent's;
- the rules: the highest lower bound (`Comparison.choice`, what the tool sends), the highest
  point forecast, and the one agent whose mean forecast over all starts is best (one agent for
  every start, what a user without per-start forecasts would do); and, where the chosen
  agent's lead over the runner-up is measurable (its paired interval above 0), how often the
  re-runs agree that it is better.

Run ``python benchmarks/compare.py --store DIR --json OUT.json``. The last line is the JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

import competency as cp
from competency.compare import compare
from competency.evaluate import ground_truth
from competency.experiment import Given, prepare
from competency.presets import get_preset
from competency.stages import store


class WeakLQR:
    """The LQR with its gain scaled by ``scale`` < 1: a deliberately weak agent."""

    deterministic = True

    def __init__(self, lqr, scale: float):
        self.lqr, self.scale, self.name = lqr, scale, f"lqr x{scale:g}"

    def reset(self, s0, task=None):
        return None

    def act(self, carry, obs):
        _, a = self.lqr.act(None, obs * self.scale)
        return None, a


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="cartpole-stochastic")
    ap.add_argument("--store", type=Path, default=Path("compare-store"))
    ap.add_argument("--preset", default="demo")
    ap.add_argument("--model", type=Path, help="a default RVAE checkpoint (default: train one)")
    ap.add_argument("--planner", type=Path, help="the MPC agent's RNN (default: train one)")
    ap.add_argument("--starts", type=int, default=200)
    ap.add_argument("--real", type=int, default=20, help="re-runs per start and agent (R)")
    ap.add_argument("--samples", type=int, default=50, help="forecasts per start and agent (N)")
    ap.add_argument("--weak", type=float, default=0.5)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    task, preset = cp.get_task(args.variant), get_preset(args.preset)
    given = Given("mpc", [args.model] if args.model else None, args.planner)
    with store(args.store / task.name, print) as cache:
        setup = prepare(task, preset, cache, seed=0, device="cpu", kinds=["rvae"], given=given)
    lqr = task.make_agent("lqr")
    # the weak agent first: where forecasts tie, the choice goes to the agent given first
    agents = {"weak": WeakLQR(lqr, args.weak), "mpc": setup.policy, "lqr": lqr}
    trained = time.perf_counter() - t0
    truth = {n: ground_truth(task, a, args.starts, args.real, seed=0) for n, a in agents.items()}
    s0 = truth["weak"].s0
    assert all(np.array_equal(t.s0, s0) for t in truth.values())  # the same starts
    rates = np.stack([t.true_p for t in truth.values()])  # [G, B]
    real_s = time.perf_counter() - t0 - trained
    t1 = time.perf_counter()
    c = compare(next(iter(setup.models.values())), task, agents, s0, args.samples, seed=0)
    forecast_s = time.perf_counter() - t1
    B = s0.shape[0]
    best = rates.max(0)
    p = c.probability
    rules = {
        "highest lower bound (sent)": c.choice,
        "highest point forecast": p.argmax(0),
        "one agent, best mean forecast": np.full(B, int(p.mean(1).argmax())),
    }
    scored = {}
    for rule, choice in rules.items():
        got = rates[choice, np.arange(B)]
        scored[rule] = {
            "truly_best": float((got == best).mean()),
            "regret": float((best - got).mean()),
        }
    order = np.argsort(-p, axis=0, kind="stable")
    runner = np.where(order[0] == c.choice, order[1], order[0])
    _, low, _ = (np.array(x) for x in zip(*[
        [v[b] for v in c.difference(int(c.choice[b]), int(runner[b]))] for b in range(B)
    ], strict=True))  # fmt: skip
    sure = low > 0
    agree = rates[c.choice, np.arange(B)] > rates[runner, np.arange(B)]
    out = {
        "command": shlex.join([Path(sys.executable).name, *sys.argv]),
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} "
        "torch threads",
        "agents": list(agents),
        "real_success_rate": dict(zip(agents, rates.mean(1).tolist(), strict=True)),
        "forecast_success_rate": dict(zip(agents, p.mean(1).tolist(), strict=True)),
        "sent": {n: float((c.choice == g).mean()) for g, n in enumerate(agents)},
        "rules": scored,
        "measurable_leads": int(sure.sum()),
        "measurable_leads_the_reruns_agree": float(agree[sure].mean()) if sure.any() else None,
        "starts": B,
        "real": args.real,
        "samples": args.samples,
        "seconds": {
            "train": trained,
            "reruns": real_s,
            "compare": forecast_s,
            "all": time.perf_counter() - t0,
        },  # fmt: skip
    }
    lines = ["| rule | truly best | regret (mean re-run rate lost) |", "|---|---|---|"]
    lines += [f"| {r} | {v['truly_best']:.3f} | {v['regret']:.4f} |" for r, v in scored.items()]
    out["markdown"] = "\n".join(lines)
    print(out["markdown"])
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
