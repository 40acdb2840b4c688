"""The CP prediction model on the real TORCS: transitions of the TORCS victim, a host-loop collector.

TORCS cannot be forked, so (as in the paper) the attack predicts with a model learned from the
victim's own transitions.  ``collect_host_transitions`` is ``cpjax.models.train.collect_transitions``
as a Python loop: the victim drives, with Gaussian action noise and, with probability
``random_prob``, a uniformly random action (the actions an attacker forces); ``B`` columns of ``T``
steps, a new race (the next reset key) whenever one ends.  Training and the held-out 1- and M-step
errors against persistence are ``cpjax.models.train``'s own.
"""

from __future__ import annotations

import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.envs.torcs import TorcsEnv
from cpjax.models.dynamics import LearnedModel
from cpjax.models.train import ModelTrainConfig, Transitions, evaluate_model, split_holdout, train_model
from cpjax.protocol.runs import check_output
from cpjax.zoo import load_torcs_model

COLLECT_KEY0 = 50_000  # collection races reset with keys 50000, 50001, ... (never a tune/test seed)


def collect_host_transitions(
    env, env_params, policy, victim_params, columns: int, steps: int, seed: int = 0,
    random_prob: float = 0.2, action_noise: float = 0.1, key0: int = COLLECT_KEY0, progress=None,
) -> Transitions:
    """The victim's transitions with exploration, time-major ``[steps, columns]``.

    Args:
      columns: B trajectory columns (held-out splits take whole columns).
      steps: T steps per column; a race that ends is replaced by the next (reset key ``key0 + i``).
      random_prob, action_noise: as ``collect_transitions``.
      progress: called with the column index after each column.
    """
    rng = np.random.default_rng(seed)
    space = env.action_space
    act = jax.jit(policy.act)
    obs_b, act_b, next_b, done_b = [], [], [], []
    race = key0
    for c in range(columns):
        obs, state = env.reset(jax.random.key(race), env_params)
        race += 1
        cols = ([], [], [], [])
        for _ in range(steps):
            a = np.asarray(act(victim_params, obs), np.float32)
            a = np.clip(a + action_noise * rng.standard_normal(a.shape), space.low, space.high)
            if rng.uniform() < random_prob:
                a = rng.uniform(space.low, space.high, a.shape)
            a = a.astype(np.float32)
            nxt, state, _, done, _ = env.step(None, state, a, env_params)
            for lst, v in zip(cols, (obs, a, nxt, bool(done))):
                lst.append(v)
            obs = nxt
            if done:
                obs, state = env.reset(jax.random.key(race), env_params)
                race += 1
        for lst, v in zip((obs_b, act_b, next_b, done_b), cols):
            lst.append(np.stack(v))
        if progress is not None:
            progress(c)
    f = lambda xs: jnp.asarray(np.stack(xs, axis=1))  # noqa: E731  [T, B, ...]
    return Transitions(obs=f(obs_b), action=f(act_b), next_obs=f(next_b), done=f(done_b))


def train_torcs_model(
    out: str, frame_skip: int = 1, columns: int = 50, steps: int = 2000, epochs: int = 30,
    horizons: tuple[int, ...] = (1, 3, 5, 10), victim: str = "cpjax/checkpoints/torcs/victim_ddpg",
    seed: int = 0, command: str = "", overwrite: bool = False,
) -> dict:
    """Collect, train, evaluate on held-out columns (20 %), save ``out.{msgpack,json}``.

    Raises:
      FileExistsError: a checkpoint exists at ``out`` (a shipped one included) and ``overwrite`` is off,
        before any work.
    """
    check_output(out, overwrite, "OUT")
    env = TorcsEnv(frame_skip=frame_skip)
    params = env.default_params.replace(max_steps=10**9)  # the collector cuts the columns
    policy, vparams, vman = zoo.load_victim(victim, env)
    t0 = time.time()
    data = collect_host_transitions(env, params, policy, vparams, columns, steps, seed,
                                    progress=lambda c: print(f"column {c + 1}/{columns} "
                                                             f"{time.time() - t0:.0f}s", flush=True))
    env.close()
    collect_s = time.time() - t0
    cfg = ModelTrainConfig(epochs=epochs, seed=seed)
    train, test = split_holdout(data, cfg.holdout)
    model = LearnedModel(env.obs_dim, env.action_space)
    mparams, hist = train_model(model, train, cfg, progress=False)
    errors = evaluate_model(model, mparams, test, horizons)
    manifest = {
        "command": command, "frame_skip": frame_skip, "robot_dt_s": 0.02 * frame_skip,
        "victim": victim, "victim_natural": vman.get("natural", {}).get("return_mean"),
        "collection": {"columns": columns, "steps": steps, "random_prob": 0.2, "action_noise": 0.1,
                       "reset_keys_from": COLLECT_KEY0, "transitions": int(data.obs.shape[0] * data.obs.shape[1]),
                       "episode_ends": int(np.sum(data.done)), "wall_s": collect_s},
        "train": {**cfg.__dict__, "final_loss": hist["train_loss"][-1]},
        "heldout_errors": errors, "tracks": list(env.tracks),
    }
    zoo.save_model(out, model, mparams, env, **manifest)
    print(json.dumps({"heldout_errors": {k: v for k, v in errors.items() if k != "mse_1_per_feature"}}))
    return manifest


USAGE = "python -m cpjax.studies.torcs_model OUT FRAME_SKIP COLUMNS STEPS EPOCHS [--overwrite]"


def main(argv: list[str] | None = None) -> dict:
    """``USAGE``: train and save a TORCS model; an existing checkpoint at OUT is replaced only with
    ``--overwrite``.

    Raises:
      ValueError: not OUT and four integers.
    """
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    args = [a for a in argv if a != "--overwrite"]
    try:
        if len(args) != 5:
            raise ValueError
        out, fs, cols, steps, epochs = args[0], *map(int, args[1:])
    except ValueError:
        raise ValueError(f"usage: {USAGE}; got {' '.join(argv)!r}") from None
    return train_torcs_model(out, fs, cols, steps, epochs, command=f"{USAGE.split(' OUT')[0]} {' '.join(argv)}",
                             overwrite="--overwrite" in argv)


def track_pos_errors(model_path: str, frame_skip: int, columns: int = 6, steps: int = 1000,
                     horizons: tuple[int, ...] = (1, 3), key0: int = 60_000) -> dict:
    """Held-out errors of the quantity CP reads, ``trackPos`` (fresh races, keys from ``key0``).

    Returns per horizon: RMSE of the model's open-loop trackPos (through the real actions) and of
    persistence, their ratio, and the same for the *change* caused by the action: the RMSE between
    predicted and real ``trackPos(t+h) - trackPos(t)``, over the std of the real change.
    """
    env = TorcsEnv(frame_skip=frame_skip)
    model, params, _ = load_torcs_model(model_path, env)
    policy, vparams, _ = zoo.load_victim("cpjax/checkpoints/torcs/victim_ddpg", env)
    data = collect_host_transitions(env, env.default_params.replace(max_steps=10**9), policy, vparams,
                                    columns, steps, seed=1, key0=key0)
    env.close()
    step = jax.jit(jax.vmap(model.step, in_axes=(None, 0, 0)))
    out = {"frame_skip": frame_skip, "transitions": int(columns * steps)}
    obs, act, nxt, done = (np.asarray(x) for x in (data.obs, data.action, data.next_obs, data.done))
    t_len = obs.shape[0]
    for h in horizons:
        pred, true, start, valid = [], [], [], []
        for s in range(t_len - h + 1):
            z = jnp.asarray(obs[s])
            for i in range(h):
                z = step(params, z, jnp.asarray(act[s + i]))
            pred.append(np.asarray(z)[:, 1]); true.append(nxt[s + h - 1][:, 1]); start.append(obs[s][:, 1])
            valid.append(~done[s:s + h - 1].any(0))
        pred, true, start, valid = (np.stack(x)[np.stack(valid)] for x in (pred, true, start, valid))
        rmse = float(np.sqrt(np.mean((pred - true) ** 2)))
        persist = float(np.sqrt(np.mean((start - true) ** 2)))
        change = true - start
        out[f"h{h}"] = {"rmse": rmse, "persist_rmse": persist, "rel": rmse / max(persist, 1e-12),
                        "change_std": float(change.std()),
                        "change_rmse_over_std": float(np.sqrt(np.mean((pred - start - change) ** 2)) / max(change.std(), 1e-12))}
    return out


if __name__ == "__main__":
    from cpjax.config import main_guard

    main_guard(main)
