"""Pieces shared by the PPO and DDPG trainers: checkpoint plumbing, the thin Python loop."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import checkpoint
from cpjax.types import PyTree


class RolloutSchedule:
    """The iteration arithmetic of an on-policy config with ``num_envs``, ``rollout_len`` and ``total_steps``."""

    @property
    def steps_per_iter(self) -> int:
        return self.num_envs * self.rollout_len

    @property
    def num_iters(self) -> int:
        return max(1, self.total_steps // self.steps_per_iter)

__all__ = [
    "checkpoint_exists",
    "config_dict",
    "last_episode_stats",
    "save_train_state",
    "load_train_state",
    "run_loop",
    "scalars",
    "masked_mean",
    "bind_last",
]


def bind_last(fn: Callable, last: Any) -> Callable:
    """``fn`` with ``last`` appended as its final *positional* argument.

    Unlike ``functools.partial(fn, x=...)`` this hits the same jit cache entry as calling ``fn``
    positionally.
    """

    def bound(*args):
        return fn(*args, last)

    bound.__wrapped__ = fn
    return bound


def masked_mean(x: Any, mask: Any) -> Any:
    """Mean of ``x`` where ``mask`` (same shape); NaN where the mask is empty."""
    mask = jnp.asarray(mask, jnp.float32)
    n = mask.sum()
    return jnp.where(n > 0, (x * mask).sum() / jnp.maximum(n, 1.0), jnp.nan)


def config_dict(config: Any) -> dict:
    """A frozen config dataclass as a JSON-able dict (tuples become lists)."""

    def plain(x):
        if isinstance(x, dict):
            return {str(k): plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        return x

    return plain(dataclasses.asdict(config))


def checkpoint_exists(path: str | Path) -> bool:
    """Whether ``NAME.msgpack`` and ``NAME.json`` of a checkpoint exist (``path`` as in ``save``)."""
    p = Path(path)
    if p.suffix in (".msgpack", ".json"):
        p = p.with_suffix("")
    return p.with_suffix(".msgpack").exists() and p.with_suffix(".json").exists()


def _is_key(x: Any) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _keys_to_data(tree: PyTree) -> PyTree:
    """Typed PRNG keys -> their raw uint32 data (msgpack cannot store key arrays)."""
    return jax.tree_util.tree_map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def save_train_state(
    path: str | Path, state: PyTree, *, algo: str, env_name: str, config: Any, extra: dict | None
) -> None:
    manifest = {
        "algo": algo,
        "env": env_name,
        "seed": config.seed,
        "config": config_dict(config),
        **(extra or {}),
    }
    checkpoint.save(path, _keys_to_data(state), manifest)


def load_train_state(
    path: str | Path,
    template_fn: Callable[[], PyTree],
    *,
    algo: str,
    env_name: str,
    config: Any,
    may_differ: tuple[str, ...] = ("total_steps",),
) -> tuple[PyTree, dict]:
    """Load a train state saved by :func:`save_train_state`, checking algo, env and config.

    ``template_fn()`` builds a state of the expected structure; it is only called once the
    manifest matches.

    Raises:
      cpjax.checkpoint.CheckpointError: naming the first config field that differs (fields in
        ``may_differ``, e.g. ``total_steps`` to train longer, are allowed to).
    """
    manifest = checkpoint.load_manifest(path)
    saved, now = manifest.get("config", {}), config_dict(config)
    if manifest.get("algo") == algo and manifest.get("env") == env_name:
        for k, v in now.items():
            if k not in may_differ and saved.get(k) != v:
                raise checkpoint.CheckpointError(
                    f"checkpoint {path} was trained with {k}={saved.get(k)!r}, "
                    f"this config has {k}={v!r}"
                )
    template = template_fn()
    tree, manifest = checkpoint.load(
        path, _keys_to_data(template), expect={"algo": algo, "env": env_name}
    )

    def restore(t, x):
        if _is_key(t):
            return jax.random.wrap_key_data(jnp.asarray(x), impl=jax.random.key_impl(t))
        return jnp.asarray(x, dtype=jnp.asarray(t).dtype)

    return jax.tree_util.tree_map(restore, template, tree), manifest


def last_episode_stats(env_state: Any) -> dict:
    """Mean last-completed-episode return/length over the envs that finished one (NaN if none).

    Args:
      env_state: a batched ``cpjax.envs.wrappers.EpisodeStatsState`` (leaves ``[B]``).
    """
    has = env_state.episodes > 0
    return {
        "last_return": masked_mean(env_state.last_return, has),
        "last_length": masked_mean(env_state.last_length, has),
    }


def scalars(metrics: dict) -> dict[str, float]:
    """Last entry of every (stacked) metric as a Python float."""
    out = {}
    for k, v in jax.device_get(metrics).items():
        v = np.asarray(v)
        out[k] = float(v.reshape(-1)[-1]) if v.size else float("nan")
    return out


def evaluate_deterministic(
    venv: Any, act: Callable[[Any], Any], env_params: PyTree, key: jax.Array, num_envs: int, steps: int
) -> dict:
    """One episode (at most ``steps``) in each of ``num_envs`` auto-reset envs under ``act(obs [B, D])``.

    Returns:
      ``return_mean``, ``return_std``, ``return_min``, ``length_mean``, ``completed`` (fraction of
      episodes that ended within ``steps``).
    """
    k_reset, k_run = jax.random.split(key)
    obs, env_state = venv.reset(k_reset, env_params)

    def one(carry, k):
        env_state, obs, alive, ret, length = carry
        obs, env_state, reward, done, _ = venv.step(k, env_state, act(obs), env_params)
        ret = ret + jnp.where(alive, reward, 0.0)
        length = length + alive.astype(jnp.int32)
        return (env_state, obs, alive & ~done, ret, length), None

    init = (env_state, obs, jnp.ones(num_envs, bool), jnp.zeros(num_envs), jnp.zeros(num_envs, jnp.int32))
    (_, _, alive, ret, length), _ = jax.lax.scan(one, init, jax.random.split(k_run, steps))
    return {
        "return_mean": ret.mean(),
        "return_std": ret.std(),
        "return_min": ret.min(),
        "length_mean": length.mean(),
        "completed": 1.0 - alive.mean(),
    }


def checkpointing_hook(
    save: Callable[[PyTree], None],
    checkpoint_path: Any,
    checkpoint_every: int,
    on_call: Callable[[PyTree, dict], Any] | None,
) -> Callable[[PyTree, dict], bool]:
    """The ``on_call`` of :func:`run_loop`: save every ``checkpoint_every`` calls, then the user's hook.

    Returns True (stop) when the user's ``on_call`` does.
    """
    calls = [0]

    def hook(state: PyTree, row: dict) -> bool:
        calls[0] += 1
        if checkpoint_path is not None and checkpoint_every > 0 and calls[0] % checkpoint_every == 0:
            save(state)
        return bool(on_call(state, row)) if on_call is not None else False

    return hook


def train_resumable(
    update: Callable[[PyTree], tuple[PyTree, dict]],
    init: Callable[[], PyTree],
    load: Callable[[], PyTree],
    save: Callable[[PyTree], None],
    *,
    checkpoint_path: Any,
    checkpoint_every: int,
    resume: bool,
    on_call: Callable[[PyTree, dict], Any] | None,
    **loop: Any,
) -> tuple[PyTree, list[dict]]:
    """Start (``init``) or resume (``load``, if ``resume`` and a checkpoint exists), run
    :func:`run_loop` (``loop``: its keyword arguments) saving every ``checkpoint_every`` calls, and
    save at the end; without a ``checkpoint_path`` nothing is loaded or saved.  Returns
    ``(state, history)``."""
    if resume and checkpoint_path is not None and checkpoint_exists(checkpoint_path):
        state = load()
    else:
        state = init()
    hook = checkpointing_hook(save, checkpoint_path, checkpoint_every, on_call)
    state, history = run_loop(update, state, on_call=hook, **loop)
    if checkpoint_path is not None:
        save(state)
    return state, history


def run_loop(
    update: Callable[[PyTree], tuple[PyTree, dict]],
    state: PyTree,
    *,
    iteration: Callable[[PyTree], int],
    num_iters: int,
    iters_per_call: int,
    steps_per_iter: int,
    progress: bool,
    desc: str,
    on_call: Callable[[PyTree, dict], None] | None = None,
) -> tuple[PyTree, list[dict]]:
    """Call the jitted ``update`` until ``iteration(state) >= num_iters``, with a tqdm bar.

    Returns:
      ``(state, history)``; ``history`` holds one dict of floats per call (the metrics of the
      call's last iteration, plus ``iteration``, ``env_steps``, ``wall_s``).  ``on_call(state, row)``
      may return True to stop early.
    """
    from tqdm.auto import tqdm

    start_it = iteration(state)
    n_calls = max(0, -(-(num_iters - start_it) // iters_per_call))
    history: list[dict] = []
    t0 = time.perf_counter()
    with tqdm(total=n_calls, desc=desc, disable=not progress, dynamic_ncols=True) as bar:
        for _ in range(n_calls):
            state, metrics = update(state)
            row = scalars(metrics)
            it = iteration(state)
            row.update(iteration=it, env_steps=it * steps_per_iter, wall_s=time.perf_counter() - t0)
            history.append(row)
            stop = on_call(state, row) if on_call is not None else False
            bar.set_postfix(
                ret=f"{row.get('last_return', float('nan')):.3g}",
                sps=f"{(it - start_it) * steps_per_iter / max(row['wall_s'], 1e-9):.0f}",
            )
            bar.update(1)
            if stop:  # on_call returned True: stop early (e.g. a wall-clock budget)
                break
    return state, history
