"""The suite's pipeline (`benchmarks/models.py`): how much of everything (`Sizes`), the
scores of one model's forecasts, each row's training data (`DataSpec`), ground truth, trust
check and models trained, forecast and scored (`run_row`). The tables and the command line
stay in ``models.py``."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import torch

import competency as cp
from competency.data import AGENT_NOISE
from competency.evaluate import (
    bootstrap_interval,
    expected_calibration_error,
    oracle_seeds,
    real_successes,
)
from competency.experiment import ends_early, may_end_early
from competency.trust import SAMPLES as TRUST_SAMPLES
from competency.trust import trust
from suite_rows import NoisyController, Row

INSTANCE_OFFSET = 1_000_000
"""Instance ``i`` is the reset seed ``INSTANCE_OFFSET + i`` (as `ground_truth` with seed 0)."""

MAX_ENVS = 2000
"""Real env copies stepped at once (``--max-envs``)."""

UNCERTAIN = (0.05, 0.95)
"""A start is uncertain when its true probability lies strictly between these."""


# ---------------------------------------------------------------------------------------
# Sizes


@dataclass(frozen=True)
class Sizes:
    """How much of everything; the same for every row."""

    episodes: int = 800
    """Training episodes (docs/results/models.md, one recipe for every row: 800 x 40
    served all eleven rows, where 400 x 80 missed Walker2d and 1,600 x 20 the hidden noise
    of a Hopper)."""
    collect_horizon: int = 40
    """Steps per training episode (fewer where the env ends an episode)."""
    epochs: int = 15
    """Training epochs (early stopping may end sooner)."""
    instances: int = 200
    """``B``, starting states scored."""
    reruns: int = 20
    """``R``, real re-runs per instance for its true probability."""
    samples: int = 100
    """``N``, forecasts per instance (cheap beside training; fewer would add their sampling
    noise, p (1 - p) / N, to every model's Brier score)."""


SIZES = {
    "default": Sizes(),
    "tiny": Sizes(episodes=24, collect_horizon=12, epochs=1, instances=6, reruns=3, samples=3),
}
"""Named sizes (``--size``); single flags override them."""


# ---------------------------------------------------------------------------------------
# Scores


def scores(f: np.ndarray, o: np.ndarray, k: np.ndarray, R: int) -> dict[str, Any]:
    """One model's scores from its forecast probabilities ``f [B]``, the scored outcomes
    ``o [B]`` and the re-runs' successes ``k [B]`` out of ``R``."""
    per_instance = cp.rerun_brier(f, k, R)  # [B]
    low, high = bootstrap_interval(per_instance)
    return {
        "brier_reruns": float(per_instance.mean()),
        "brier_reruns_low": low,
        "brier_reruns_high": high,
        "brier_scored": cp.brier_score(f, o),
        "ece_reruns": expected_calibration_error(f, k / R),
        "per_instance": per_instance,
    }


def truth_summary(o: np.ndarray, k: np.ndarray, R: int) -> dict[str, float]:
    """The row's success rates, uncertain share, oracle and base-rate Brier."""
    q = k / R
    base = float(k.sum() / (len(k) * R))
    return {
        "success_scored": float(o.mean()),
        "success_reruns": base,
        "uncertain": float(np.mean((q > UNCERTAIN[0]) & (q < UNCERTAIN[1]))),
        "oracle": cp.oracle_brier(k, R),
        "base_rate_brier": float(cp.rerun_brier(np.full(len(k), base), k, R).mean()),
    }


def paired(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    mean, low, high = cp.paired_interval(a, b)
    return {"mean": mean, "low": low, "high": high}


def pairs(kinds: Sequence[str]) -> list[tuple[str, str]]:
    """(rvae, other) for every other kind run, where the rvae is run."""
    return [("rvae", k) for k in kinds if k != "rvae"] if "rvae" in kinds else []


# ---------------------------------------------------------------------------------------
# The pipeline


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def rerun_successes(
    row: Row,
    policy: NoisyController,
    s0: np.ndarray,
    params: dict[str, np.ndarray],
    seeds: np.ndarray,
    R: int,
    max_envs: int = MAX_ENVS,
) -> np.ndarray:
    """``[B]`` successes in R re-runs of the row from each start ``s0 [B, S]`` (re-run
    streams from ``seeds [B]``, `oracle_seeds`), stepped ``max_envs`` env copies at a time
    (a MuJoCo copy holds its own model and data)."""
    k = np.zeros(len(s0), np.int64)
    step = max(1, max_envs // R)
    for i in range(0, len(s0), step):
        j = min(len(s0), i + step)
        part = {name: v[i:j] for name, v in params.items()}
        k[i:j] = real_successes(
            row.make_env, policy, row.success, s0[i:j], seeds[i:j], R, row.horizon, params=part
        )
    return k


def ground_truth(row: Row, sizes: Sizes, max_envs: int = MAX_ENVS) -> dict[str, Any]:
    """Scored outcomes and re-run successes of the row's instances, as
    `competency.evaluate.ground_truth` draws them (`rerun_successes`)."""
    B, R, T = sizes.instances, sizes.reruns, row.horizon
    policy = row.policy()
    seeds = np.arange(B, dtype=np.int64) + INSTANCE_OFFSET
    real = cp.rollout(row.make_env, policy, seeds, T)
    o = cp.met(row.success, real)
    s0 = real.obs[:, 0]
    k = rerun_successes(row, policy, s0, real.params, seeds, R, max_envs)
    out = {"seeds": seeds, "s0": s0, "params": real.params, "outcomes": o, "successes": k}
    rerun_seeds = oracle_seeds(seeds, R)  # [B, R]
    factors = row.factors(rerun_seeds)
    if factors is not None:
        # each re-run's success is not kept by real_successes: run them once more, by factor
        out["factor_check"] = factor_check(row, policy, s0, real.params, rerun_seeds, factors)
    return out


def factor_check(
    row: Row,
    policy: NoisyController,
    s0: np.ndarray,
    params: dict[str, np.ndarray],
    rerun_seeds: np.ndarray,
    factors: np.ndarray,
    max_instances: int = 50,
) -> dict[str, float]:
    """Success rate of re-runs whose hidden factor lies below and above its median, on the
    first ``max_instances`` instances with 4 re-runs each (``rerun_seeds [B, R]``)."""
    n = min(len(s0), max_instances)
    r = min(4, rerun_seeds.shape[1])
    seeds = rerun_seeds[:n, :r].reshape(-1)
    runs = cp.rollout(
        row.make_env,
        policy,
        seeds,
        row.horizon,
        states=np.repeat(s0[:n], r, 0),
        params={name: np.repeat(v[:n], r, 0) for name, v in params.items()},
    )
    ok = cp.met(row.success, runs)
    f = factors[:n, :r].reshape(-1)
    low = f <= np.median(f)
    return {
        "runs": int(len(ok)),
        "success_low_factor": float(ok[low].mean()),
        "success_high_factor": float(ok[~low].mean()),
    }


@dataclass(frozen=True)
class DataSpec:
    """What the training data of every row is (``--data``): random actions, or the row's
    agent in the loop with exploration noise and a share of random-action episodes."""

    agent: bool = False
    """Collect with the row's agent (its own action noise included) in the loop."""
    noise: float = 0.0
    """The exploration noise's std on the agent's actions, x half the action range."""
    mix: float = 0.0
    """The share of the episodes that take random actions instead."""
    auto: bool = False
    """The library's rule (`competency.experiment.ends_early`): random actions, unless the
    env ends random episodes early beside the agent's, then the agent's with
    `competency.data.AGENT_NOISE`."""

    @classmethod
    def parse(cls, text: str) -> DataSpec:
        """``random``, ``auto``, or ``agent:NOISE`` / ``agent:NOISE:MIX`` (``agent:0.3:0.5``:
        the agent with noise 0.3 in half the episodes, random actions in the other half)."""
        parts = text.split(":")
        try:
            if parts == ["random"]:
                return cls()
            if parts == ["auto"]:
                return cls(auto=True)
            if parts[0] == "agent" and len(parts) in (2, 3):
                values = [float(p) for p in parts[1:]] + [0.0]
                spec = cls(True, values[0], values[1])
                if spec.noise >= 0 and 0 <= spec.mix <= 1:
                    return spec
        except ValueError:
            pass
        raise SystemExit(f"--data must be random, auto or agent:NOISE[:MIX], got {text!r}")

    def text(self) -> str:
        if self.auto:
            return (
                f"the library's rule (the row's agent with exploration noise {AGENT_NOISE:g} "
                "where random episodes end early, else random actions)"
            )
        if not self.agent:
            return "random actions"
        mixed = f", {self.mix:.0%} of the episodes random actions" if self.mix else ""
        return f"the row's agent with exploration noise {self.noise:g} (x half range){mixed}"

    def collect(self, row: Row, sizes: Sizes) -> cp.Trajectories:
        """The row's training data (seed 0): random-action episodes of
        ``sizes.collect_horizon`` steps, the agent's of the row's horizon (as
        `competency.experiment.prepare` collects a task's)."""
        if self.auto:
            random = cp.collect(row.make_env, sizes.episodes, sizes.collect_horizon, seed=0)
            if not may_end_early(random.lengths, sizes.collect_horizon):
                return random
            agent = cp.collect(
                row.make_env, sizes.episodes, row.horizon, seed=0, policy=row.policy(),
                noise=AGENT_NOISE,
            )  # fmt: skip
            early = ends_early(random.lengths, agent.lengths, sizes.collect_horizon)
            return agent if early else random
        if not self.agent:
            return cp.collect(row.make_env, sizes.episodes, sizes.collect_horizon, seed=0)
        return cp.collect(
            row.make_env, sizes.episodes, row.horizon, seed=0, policy=row.policy(),
            noise=self.noise, mix=self.mix,
        )  # fmt: skip


MISS = 0.3
"""A forecast misses where its probability is more than this from the re-runs' frequency
(as `benchmarks/trust.py` counts a miss)."""


def trust_check(
    model: torch.nn.Module, fc: cp.Forecast, row: Row, f: np.ndarray, q: np.ndarray
) -> dict[str, Any]:
    """The trust warning on one model's forecasts: how many instances miss (``|f - q| >
    MISS``, ``q [B]`` the re-runs' frequency), the AUROC of `competency.trust.trust`'s
    score for picking them out (None where none or all miss), the share of instances the
    low-trust warning flags, and how many of the flagged miss; the share of the checked
    forecasts that trust sees end (``trust_ended``, from the data) and that the env's own
    rule ends (``rule_ended``); the AUROC of `competency.trust.Trust.risk` (``risk_auroc``,
    the forecast's own spread ``f (1 - f)``) and of an ensemble's members' disagreement."""
    from sklearn.metrics import roc_auc_score

    def auroc(score: np.ndarray | None) -> float | None:
        ok = score is not None and 0 < miss.sum() < len(miss)
        return float(roc_auc_score(miss, score)) if ok else None

    # seconds a step, for `Trust.leaves_at` alone (MountainCar has none: there, steps)
    dt = float(getattr(row.make_env().unwrapped, "dt", 1.0))
    miss = np.abs(f - q) > MISS
    out: dict[str, Any] = {"misses": int(miss.sum())}
    forecasts = {"": fc}
    if row.ends is not None:
        forecasts["_ended"] = held = ended(fc, row.ends)
        # the row's criterion is its env's end, so holding the states changes no outcome
        assert np.array_equal(cp.probability(held, row.success), f)
        n = min(fc.obs.shape[1], TRUST_SAMPLES)
        out["rule_ended"] = float(row.ends(fc.obs[:, :n, 1:-1]).any(-1).mean())
    for suffix, each in forecasts.items():
        t = trust(model, each, dt, row.success)
        out.update(
            {
                f"trust_auroc{suffix}": auroc(t.score),
                f"risk_auroc{suffix}": auroc(t.risk),
                f"warned{suffix}": float(t.low.mean()),
                f"warned_misses{suffix}": int((t.low & miss).sum()),
                f"trust_score{suffix}": t.score,
                f"trust_ended{suffix}": None if t.ended is None else float(t.ended.mean()),
                f"disagree_auroc{suffix}": auroc(t.disagreement),
            }
        )
    return out


def ended(fc: cp.Forecast, ends: Callable[[np.ndarray], np.ndarray]) -> cp.Forecast:
    """``fc`` with each trajectory held from the first state at which the env's rule
    ``ends`` would end the episode: that state repeated, zero actions, as `competency.rollout`
    pads a real episode that ended (the forecast stops where the env would)."""
    B, N, T1, S = fc.obs.shape
    done = ends(fc.obs)  # [B, N, T+1]
    first = np.where(done.any(-1), done.argmax(-1), T1)  # [B, N] the state it ends at
    t = np.arange(T1)
    last = np.minimum(first, T1 - 1)[..., None, None]  # [B, N, 1, 1]
    held = np.take_along_axis(fc.obs, np.broadcast_to(last, (B, N, 1, S)), 2)  # [B, N, 1, S]
    obs = np.where((t > first[..., None])[..., None], held, fc.obs)
    actions = np.where((t[:-1] >= first[..., None])[..., None], 0.0, fc.actions)
    return replace(fc, obs=obs.astype(fc.obs.dtype), actions=actions.astype(fc.actions.dtype))


def run_row(
    row: Row,
    sizes: Sizes,
    kinds: Sequence[str],
    seeds: Sequence[int],
    max_envs: int,
    spec: DataSpec = DataSpec(),
) -> dict[str, Any]:
    """Everything of one row: data, ground truth, and every model of every seed scored."""
    t_row = time.perf_counter()
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    data = spec.collect(row, sizes)
    timing["collect"] = time.perf_counter() - t0
    log(
        f"[{row.name}] collected {data.n_episodes} x {data.horizon} steps of "
        f"{spec.text()}: {data.meta['policy']} (mean episode {data.lengths.mean():.0f} steps): "
        f"{timing['collect']:.1f} s"
    )
    t0 = time.perf_counter()
    truth = ground_truth(row, sizes, max_envs)
    timing["ground truth"] = time.perf_counter() - t0
    o, k, R = truth["outcomes"], truth["successes"], sizes.reruns
    summary = truth_summary(o, k, R)
    log(
        f"[{row.name}] ground truth {sizes.instances} x (1 + {R}) real runs: "
        f"{timing['ground truth']:.1f} s; success {summary['success_reruns']:.0%}, uncertain "
        f"starts {summary['uncertain']:.0%}, oracle {summary['oracle']:.4f}"
    )
    policy = row.policy()
    # as the library's training stage: the agent's episodes run to the row's horizon for the
    # noise fit, the models train on their first collect_horizon steps (all of random ones)
    by_agent = "agent" in data.meta
    train_on = data.head(sizes.collect_horizon)
    runs: list[dict[str, Any]] = []
    for seed in seeds:
        probabilities, model_scores = {}, {}
        for kind in kinds:
            t0 = time.perf_counter()
            model = cp.make_model(kind, train_on, seed=seed)
            result = cp.train(model, train_on, epochs=sizes.epochs, seed=seed, progress=False)
            t_train = time.perf_counter() - t0
            t0 = time.perf_counter()  # as the library's training stage does after training
            collector = policy if by_agent else None
            dispersion = cp.fit_dispersion(model, data, collector, seed=seed)
            t_fit = time.perf_counter() - t0
            t0 = time.perf_counter()
            fc = cp.forecast(
                model, policy, truth["s0"], row.horizon, sizes.samples, seed, params=truth["params"]
            )
            f = cp.probability(fc, row.success)
            t_forecast = time.perf_counter() - t0
            probabilities[kind] = f
            s = scores(f, o, k, R)
            s.update(trust_check(model, fc, row, f, k / R))
            s.update(
                train_seconds=t_train,
                noise_scale=dispersion.scale if dispersion.gaps else None,
                noise_gaps={str(k): v for k, v in dispersion.gaps.items()},
                noise_beats=dispersion.beats if dispersion.gaps else None,
                noise_fit_seconds=t_fit,
                forecast_seconds=t_forecast,
                epochs_run=len(result.history),
                best_epoch=result.best_epoch,
            )
            model_scores[kind] = s
            log(
                f"[{row.name}] seed {seed} {kind}: trained {len(result.history)} epochs in "
                f"{t_train:.1f} s, noise scale {dispersion.scale:g} in {t_fit:.1f} s, forecast "
                f"{t_forecast:.1f} s; Brier {s['brier_reruns']:.4f} "
                f"(oracle {summary['oracle']:.4f})"
            )
        diffs = {
            f"{a}-{b}": paired(model_scores[a]["per_instance"], model_scores[b]["per_instance"])
            for a, b in pairs(kinds)
        }
        runs.append(
            {"seed": seed, "scores": model_scores, "paired": diffs, "probabilities": probabilities}
        )
    timing["row"] = time.perf_counter() - t_row
    return {
        "name": row.name,
        "trained_on": data.meta["policy"],
        "env_id": row.env_id,
        "env_kwargs": dict(row.env_kwargs),
        "hidden": row.hidden_text(),
        "controller": row.controller,
        "criterion": row.success.description,
        "horizon": row.horizon,
        "data": asdict(spec),
        "mean_episode": float(data.lengths.mean()),
        **summary,
        "factor_check": truth.get("factor_check"),
        "instance_seeds": truth["seeds"],
        "s0": truth["s0"],
        "outcomes": o,
        "successes": k,
        "runs": runs,
        "seconds": timing,
    }


def spread(row: dict[str, Any], kind: str) -> tuple[float, float, float]:
    """Mean, min and max over seeds of ``kind``'s Brier against the re-runs."""
    values = [run["scores"][kind]["brier_reruns"] for run in row["runs"]]
    return float(np.mean(values)), float(np.min(values)), float(np.max(values))
