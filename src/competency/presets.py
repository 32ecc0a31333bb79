"""Named presets that size every stage: ``tiny`` (tests, seconds), ``demo`` (``make demo``'s
run: ``cartpole-stochastic`` with the MPC agent, planning on a 32-wide RNN),
``quick`` (`competency reproduce` on a CPU: five variants with the MPC agent, 160
instances, N = R = 20, a small planner), ``cartpole-lqr`` (CartPole with the LQR agent at
the paper's 1000 instances and N = R = 100), ``paper`` (the paper's sizes, the MPC agent at
PDDM's M and H: GPU). How long each takes, measured: docs/reference/presets.md.

Presets stack: ``quick`` and ``cartpole-lqr`` are ``paper`` with what they change, ``demo``
is ``quick`` with what it changes.

A preset holds each component's own config; library functions take only their component's.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from competency.errors import unknown
from competency.models import MLPConfig, PaperRVAEConfig, RNNConfig, RVAEConfig, TrainConfig
from competency.policies.mpc import MPCConfig


@dataclass(frozen=True)
class Preset:
    """Sizes of one end-to-end run."""

    name: str
    """The preset's id."""
    n_episodes: int
    """Random-action episodes collected for training."""
    collect_horizon: int
    """Steps per random-action episode (short: a randomly pushed pole soon lies far from
    upright, and data of a fallen or spinning pole teaches nothing about the regime the agent
    keeps; docs/tasks.md, CartPole, compares lengths)."""
    train: TrainConfig
    """Training settings shared by the three models."""
    rvae: RVAEConfig = field(default_factory=RVAEConfig)
    """Recurrent VAE sizes."""
    rnn: RNNConfig = field(default_factory=RNNConfig)
    """Deterministic RNN sizes."""
    mlp: MLPConfig = field(default_factory=MLPConfig)
    """Probabilistic MLP sizes."""
    rvae_paper: PaperRVAEConfig = field(default_factory=PaperRVAEConfig)
    """The paper's recurrent VAE sizes (model ``"rvae-paper"``)."""
    n_instances: int = 200
    """Starting conditions scored (B)."""
    n_samples: int = 100
    """Forecasts per instance (N)."""
    n_real: int = 100
    """Real rollouts per instance for the true probability and the oracle (R)."""
    chunk: int = 20
    """Instances per chunk of the ground-truth and forecast stages: the unit any worker runs
    (`competency reproduce --backend ray`) and a rerun redoes. Part of the experiment, not
    of the backend: each chunk has its own random streams (`competency.seeds.chunk_seed`)
    and its own batch, so that every backend and worker count gives the same numbers."""
    agent: str | None = None
    """The agent assessed (None: the task's default, the LQR on CartPole)."""
    mpc: MPCConfig = field(default_factory=MPCConfig)
    """Planner settings when the agent is ``"mpc"``."""
    planner: RNNConfig = field(default_factory=lambda: RNNConfig(l1=True))
    """The MPC agent's planning RNN (its own, trained on the same data with another seed).
    An absolute-error loss, whose minimiser is the median: a ball at rest is predicted at
    rest, where squared error lets it drift (measured in docs/tasks.md, Pusher)."""
    planner_train: TrainConfig | None = None
    """The planning RNN's training settings (None: ``train``). The planner is part of the
    agent being assessed, not a world model under test: with its own settings a change to
    the world models' training leaves the agent, and so the ground truth, as it was."""

    @property
    def planner_settings(self) -> TrainConfig:
        """The planning RNN's training settings: ``planner_train``, else ``train``."""
        return self.planner_train or self.train

    def model_config(self, kind: str) -> object:
        """The config of model ``kind`` in this preset (of an ensemble ``"rvae-x5"``, its
        members')."""
        kind = kind.rsplit("-x", 1)[0] if kind.rsplit("-x", 1)[-1].isdigit() else kind
        return {
            "rvae": self.rvae,
            "rnn": self.rnn,
            "mlp": self.mlp,
            "rvae-paper": self.rvae_paper,
        }[kind]


CPU_MPC = MPCConfig(horizon=8, candidates=50)
"""A planner small enough for a CPU that still keeps the pole up from Gymnasium's starting
states (docs/tasks.md, Agents; PDDM's M = 500, H = 15 is GPU work inside a forecast)."""

PAPER = Preset(
    "paper",
    n_episodes=20000,
    collect_horizon=20,
    train=TrainConfig(epochs=100, batch_size=64),
    n_instances=1000,
    agent="mpc",
)
"""The paper's sizes: its 1000 instances, N = R = 100 (the defaults), and the MPC agent at
PDDM's M and H (the default `MPCConfig`); GPU work."""

QUICK = replace(
    PAPER,
    name="quick",
    n_episodes=6000,
    # at 16 epochs (competency 0.9) the last epoch was the best of every Pusher model
    train=TrainConfig(epochs=32, batch_size=32),
    n_instances=160,
    n_samples=20,
    n_real=20,
    mpc=MPCConfig(horizon=8, candidates=32),
    planner=RNNConfig(hidden=64, head=64, l1=True),
    planner_train=TrainConfig(epochs=16, batch_size=32),
)
"""The paper's run scaled down for a CPU: `competency reproduce` (its time:
docs/reference/presets.md)."""

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "tiny",
            n_episodes=48,
            collect_horizon=20,
            train=TrainConfig(epochs=2, batch_size=16, patience=2),
            rvae=RVAEConfig(hidden=16, layers=2, episode_latent=2, step_latent=2, encoder=16),
            rvae_paper=PaperRVAEConfig(hidden=16, latent=2, head=16),
            rnn=RNNConfig(hidden=16, head=16),
            mlp=MLPConfig(hidden=16, layers=2),
            planner=RNNConfig(hidden=16, head=16, l1=True),
            n_instances=6,
            n_samples=8,
            n_real=6,
            chunk=3,
            mpc=MPCConfig(horizon=4, candidates=16),
        ),
        replace(  # quick's data and models at half the epochs, fewer instances, a planner 3x
            # cheaper per step
            QUICK,
            name="demo",
            train=TrainConfig(epochs=16, batch_size=32),
            n_instances=120,
            planner=RNNConfig(hidden=32, head=32, l1=True),
        ),
        QUICK,
        replace(  # the paper's scoring of the LQR agent, on less data and training
            PAPER,
            name="cartpole-lqr",
            n_episodes=10000,
            train=TrainConfig(epochs=30, batch_size=32),
            agent=None,
            mpc=CPU_MPC,
        ),
        PAPER,
    )
}
"""Presets by name."""


def get_preset(name: str) -> Preset:
    """The preset ``name``, or an error listing the presets."""
    if name not in PRESETS:
        raise unknown("preset", name, PRESETS)
    return PRESETS[name]
