"""Minari datasets (Farama's standard for offline RL data) in and out, so that a user's own
robot logs are a first-class input: `load_minari` reads a local dataset as `Trajectories`
(for `train`, and `calibrate --runs`), `collect_minari` collects random-action episodes
through Minari's own `DataCollector` and writes them as a dataset. Local datasets only:
nothing is downloaded. ``minari`` (with its ``hdf5`` extra) is imported only here."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from competency.data.collect import provenance
from competency.data.store import load_trajectories
from competency.envs import EnvLike, as_env
from competency.errors import FileFormatError, InputError
from competency.seeds import action_rng, episode_seeds
from competency.types import Trajectories

PREFIX = "minari:"
"""Where a command takes a data file, ``minari:<dataset id>`` names a local Minari dataset."""


def is_minari(ref: str | Path) -> bool:
    """Whether ``ref`` names a Minari dataset: ``minari:<id>``, or a dataset's folder."""
    text = str(ref)
    return text.startswith(PREFIX) or (Path(text) / "data" / "metadata.json").is_file()


def _root(root: str | Path | None) -> Path:
    if root is not None:
        return Path(root)
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def _data_folder(ref: str | Path, root: str | Path | None) -> Path:
    text = str(ref)
    folder = _root(root) / text.removeprefix(PREFIX) if text.startswith(PREFIX) else Path(text)
    return folder / "data"


def load_data(
    ref: str | Path, env_id: str | None = None, horizon: int | None = None
) -> Trajectories:
    """A data file (`load_trajectories`) or a Minari dataset (`is_minari`, its episodes
    padded or cut to ``horizon``), checked to be of ``env_id`` where given."""
    if not is_minari(ref):
        return load_trajectories(ref, env_id=env_id)
    data = load_minari(ref, horizon=horizon)
    if env_id is not None and data.meta["env_id"] != env_id:
        raise FileFormatError(
            f"Minari dataset {ref} is of env {data.meta['env_id']!r}, not {env_id!r}"
        )
    return data


def load_minari(
    ref: str | Path, root: str | Path | None = None, horizon: int | None = None
) -> Trajectories:
    """A local Minari dataset's episodes as `Trajectories` ``obs [E, T+1, S]``, ``actions
    [E, T, A]``, ``lengths [E]``: an episode shorter than ``T`` (default: the longest) is
    padded with its last observation and zero actions, one longer is cut at ``T``.

    Args:
        ref: ``minari:<dataset id>`` (under ``root``, else ``MINARI_DATASETS_PATH``, else
            ``~/.minari/datasets``) or a dataset's folder.
        root: where dataset ids are looked up.
        horizon: ``T``.

    Raises:
        FileFormatError: no such local dataset, a damaged one, or one whose spaces are not
            1-D boxes.
    """
    import minari

    folder = _data_folder(ref, root)
    if not (folder / "metadata.json").is_file():
        raise FileFormatError(f"no local Minari dataset {ref} (looked for {folder})")
    try:
        dataset = minari.MinariDataset(folder)
        episodes = list(dataset.iterate_episodes())
        env = dataset.recover_environment()
    except Exception as e:  # h5py, json and gymnasium raise many types for a damaged one
        raise FileFormatError(f"Minari dataset {ref} cannot be read ({e})") from None
    if not episodes:
        raise FileFormatError(f"Minari dataset {ref} holds no episodes")
    first = np.asarray(episodes[0].observations)
    if first.ndim != 2 or np.asarray(episodes[0].actions).ndim != 2:
        raise FileFormatError(
            f"Minari dataset {ref} is not of 1-D box observations and actions (observations "
            f"{first.shape[1:]})"
        )
    T = horizon or max(len(e.actions) for e in episodes)
    if T < 1:
        raise InputError(f"the horizon must be at least 1 step, got {T}")
    E, S, A = len(episodes), first.shape[1], np.asarray(episodes[0].actions).shape[1]
    obs, actions = np.zeros((E, T + 1, S), np.float32), np.zeros((E, T, A), np.float32)
    lengths = np.zeros(E, np.int64)
    for i, e in enumerate(episodes):
        n = min(len(e.actions), T)
        obs[i, : n + 1] = np.asarray(e.observations)[: n + 1]
        obs[i, n + 1 :] = obs[i, n]
        actions[i, :n] = np.asarray(e.actions)[:n]
        lengths[i] = n
    if not np.isfinite(obs).all() or not np.isfinite(actions).all():
        raise FileFormatError(f"Minari dataset {ref} holds NaN or infinite values")
    meta = {**provenance(env, f"minari:{dataset.spec.dataset_id}"), "variant": None}
    return Trajectories(obs, actions, lengths, meta)


def collect_minari(
    env: EnvLike,
    dataset_id: str,
    n_episodes: int = 500,
    horizon: int = 200,
    seed: int = 0,
    root: str | Path | None = None,
) -> Path:
    """Collect ``n_episodes`` of uniform random actions through Minari's `DataCollector`
    and write them as the local dataset ``dataset_id`` (under ``root``, else
    ``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``). The reset seeds are
    `competency.collect`'s; the actions are drawn one episode after the other (so they are
    not `collect`'s batched draws). Returns the dataset's folder.

    Raises:
        InputError: a dataset of that id exists already (it is never overwritten).
    """
    import minari

    if n_episodes < 1:
        raise InputError(f"n_episodes must be >= 1, got {n_episodes}")
    folder = _root(root) / dataset_id
    if folder.exists():
        raise InputError(f"a Minari dataset {dataset_id} exists already in {folder.parent}")
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(_root(root))
    try:
        env = as_env(env)
        collector = minari.DataCollector(env)
        space, rng = collector.action_space, action_rng(seed)
        for s in episode_seeds(seed, n_episodes):
            collector.reset(seed=int(s))
            for _ in range(horizon):
                a = rng.uniform(space.low, space.high, space.shape).astype(space.dtype)
                _, _, terminated, truncated, _ = collector.step(a)
                if terminated or truncated:
                    break
        with warnings.catch_warnings():  # its advice to name an author, an email, a code link
            warnings.simplefilter("ignore", UserWarning)
            collector.create_dataset(
                dataset_id=dataset_id,
                eval_env=env.spec,
                algorithm_name="uniform-random",
                description=f"competency collect: {n_episodes} random-action episodes, seed {seed}",
            )
        collector.close()
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    return folder
