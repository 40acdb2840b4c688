"""Shipped victims and prediction models, and the factory that assembles an attack from them.

Checkpoints live in ``cpjax/checkpoints/<env>/`` as ``NAME.msgpack`` + ``NAME.json`` (flax msgpack
and a JSON manifest; never pickle).  A victim's manifest records the algorithm and its full training
config, so the network is rebuilt from the config and the arrays are checked against it on load.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from cpjax import checkpoint
from cpjax.attacks.box import obs_box
from cpjax.checkpoint import CheckpointError
from cpjax.envs.gymnasium_env import SAME_AS_MJX  # (gymnasium itself is imported lazily)
from cpjax.factories import call_factory, import_factory, module_tree, one_line  # noqa: F401 (module_tree: zoo's API)
from cpjax.models.dynamics import LearnedModel, ModelParams, SimulatorPredictor
from cpjax.types import Env, Params, Policy, PyTree

CHECKPOINTS = Path(__file__).parent / "checkpoints"
DEFAULT_VICTIM = {
    "driving": "driving/victim_ddpg",
    "driving-discrete": "driving-discrete/victim_ppo",
    "inverted_pendulum": "inverted_pendulum/victim_ppo",
    "hopper": "hopper/victim_ppo",
    "halfcheetah": "halfcheetah/victim_ppo",
    "walker2d": "walker2d/victim_ppo",
}


def resolve(path: str | Path | None, env_name: str, kind: str) -> Path:
    """A checkpoint path: explicit, else the shipped default for ``env_name`` (kind: victim|model|critic)."""
    if path:
        return Path(path)
    if env_name not in DEFAULT_VICTIM:
        hint = " (none is shipped for Atari yet: pass --victim PATH; cpjax train-atari trains one)" if env_name in (
            "pong", "breakout", "pong-jax", "breakout-jax") else ""
        if ":" in str(env_name):  # a world by name (cpjax.envs.worlds): nothing is shipped, nothing borrowed
            hint = f" (a world of your own: pass --{kind} {'module:factory' if kind == 'victim' else 'PATH'})"
        raise ValueError(f"no shipped {kind} for env {env_name!r}{hint}; allowed: {', '.join(DEFAULT_VICTIM)}")
    victim = CHECKPOINTS / DEFAULT_VICTIM[env_name]
    return victim if kind == "victim" else victim.parent / ("critic_q" if kind == "critic" else "model")


def resolve_model(model: str | Path | None, env_name: str, victim: str | Path | None = None) -> Path:
    """The prediction model a run uses: ``model`` when given, else the shipped one, but only for the victim
    it was fitted to.  A shipped model was fitted to episodes of the shipped victim (its manifest's
    ``victim_digest``); for another ``victim`` it is never borrowed.

    Raises:
      ValueError: ``victim`` is not the one the shipped model of ``env_name`` was fitted to (one line
        saying how to go on: the simulator, or a model fitted to this victim).
    """
    path = resolve(model, env_name, "model")
    if model or not victim:
        return path
    fitted = checkpoint.load_manifest(path).get("victim_digest")
    if fitted is not None and fitted == victim_digest(victim, env_name):
        return path  # the shipped victim under another name
    raise ValueError(f"--victim {victim}: the shipped model of {env_name} was fitted to the shipped victim's episodes "
                     "and is not borrowed for another victim; pass --predictor sim, or fit a model to this victim "
                     f"(cpjax train-model --env {env_name} --victim {victim} --out PATH) and pass --model PATH")


def shipped(env_name: str, kind: str = "victim") -> Path:
    """The shipped checkpoint of ``kind`` (victim | model | critic) for ``env_name``: ``resolve(None, ...)``."""
    return resolve(None, env_name, kind)


NATIVE_TASKS = ("hopper", "walker2d", "halfcheetah")  # --predictor native: cpjax.models.native


def check_native(env_name: str) -> None:
    """Refuse ``--predictor native`` for an env without a native MuJoCo copy (one line, before any work)."""
    if env_name not in NATIVE_TASKS:
        raise ValueError(f"--predictor native (native MuJoCo forks) exists for {', '.join(NATIVE_TASKS)}, "
                         f"not {env_name!r}; allowed there: model, sim")


def recorded_path(path: str | Path) -> str:
    """How a manifest records a checkpoint path: relative to the working directory when inside it
    (``cpjax/checkpoints/hopper/victim_ppo``, not one machine's absolute path), else as given."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


# ------------------------------------------------------------------------------------- victims
def _victim_policy(algo: str, config: dict, env: Env) -> Policy:
    """The exported victim's ``NetworkPolicy``, rebuilt from its training config (networks only: no
    trainer, no env, no replay buffer).  The same module as ``export_policy`` of that trainer."""
    from cpjax.agents.networks import NetworkPolicy

    if algo == "ppo":
        from cpjax.agents.ppo.networks import VictimActor, make_ppo_networks
        from cpjax.agents.ppo.train import PPOConfig

        cfg = _from_dict(PPOConfig, config)
        nets = make_ppo_networks(env.action_space, cfg.actor_hidden, cfg.critic_hidden, cfg.activation)
        return NetworkPolicy(VictimActor(actor=nets.actor, normalize=cfg.normalize_obs), env.action_space)
    if algo in ("ddpg", "td3"):
        from cpjax.agents.ddpg.networks import make_ddpg_networks
        from cpjax.agents.ddpg.train import DDPGConfig

        if env.action_space.discrete:
            raise CheckpointError(f"a {algo} victim needs a continuous action space, env {env.name!r} has {env.action_space!r}")
        cfg = _from_dict(DDPGConfig, config)
        nets = make_ddpg_networks(env.action_space.act_dim, cfg.actor_hidden, cfg.critic_hidden, cfg.activation,
                                  2 if cfg.td3 else 1)
        return NetworkPolicy(nets.actor, env.action_space)
    if algo in ("ppo-atari", "a2c-atari"):  # the same A3C network, trained by PPO or A2C
        from cpjax.agents.ppo.atari import atari_policy

        return atari_policy(env.name.removesuffix("-jax"))  # the real game or its jaxatari fork
    raise CheckpointError(f"unknown victim algorithm {algo!r}; allowed: ppo, ddpg, td3, ppo-atari, a2c-atari")


def _from_dict(cls, d: dict):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kw = {}
    for k, v in d.items():
        if k in fields:
            kw[k] = tuple(v) if isinstance(v, list) else v
    return cls(**kw)


def save_victim(path: str | Path, algo: str, config: Any, env: Env, params: Params, **manifest: Any) -> None:
    """Save an exported victim (policy params only) with a manifest that can rebuild it."""
    from cpjax.agents.common import config_dict

    checkpoint.save(path, params, {"kind": "victim", "algo": algo, "env": env.name, "config": config_dict(config), **manifest})


def load_victim(path: str | Path, env: Env) -> tuple[Policy, Params, dict]:
    """Load a victim for ``env``.

    Returns:
      ``(policy, params, manifest)`` where ``policy`` satisfies ``cpjax.types.Policy``.
    Raises:
      CheckpointError: missing files, a victim of another env, or arrays that do not match.
    """
    manifest = checkpoint.load_manifest(path)
    if manifest.get("kind") != "victim":
        raise CheckpointError(f"{path} is not a victim checkpoint (kind={manifest.get('kind')!r})")
    # a victim of a real Atari game also plays its jaxatari fork (pong -> pong-jax): what transfers
    # is the question there (cpjax atari-fidelity); any other env mismatch refuses
    if manifest.get("env") not in (env.name, env.name.removesuffix("-jax"), SAME_AS_MJX.get(env.name)):
        raise CheckpointError(f"victim {path} was trained on env={manifest.get('env')!r}, not env={env.name!r}")
    policy = _victim_policy(manifest["algo"], manifest["config"], env)
    # the parameter template from the network's init alone, never evaluated (jax.eval_shape)
    template = jax.eval_shape(lambda key: policy.init(key, env.obs_dim), jax.random.key(0))
    params, _ = checkpoint.load(path, template)
    return policy, params, manifest


_FACTORY = __import__("re").compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


def is_factory(spec: str | Path | None) -> bool:
    """``module:function`` (bring your own victim) or an imported agent (``sb3:``, ``cleanrl:``), rather
    than a cpjax checkpoint path."""
    from cpjax.agents import importers

    if importers.is_spec(spec):
        return True
    return bool(spec) and bool(_FACTORY.match(str(spec))) and not Path(str(spec)).with_suffix(".json").exists()


def load_any_victim(spec: str | Path | None, env_name: str, env: Env) -> tuple[Policy, Params, dict]:
    """A victim from a checkpoint path (default: the shipped one) or a ``module:factory`` spec.

    A factory is called as ``factory(env) -> (policy, params)``; ``policy`` must satisfy
    ``cpjax.types.Policy`` for ``env``'s action space (see ``examples/byo_victim.py``).  Any failure
    of the factory is one ``ValueError`` naming ``--victim``, the factory and what was expected.
    ``sb3:AGENT.zip[,VECNORMALIZE.pkl]`` and ``cleanrl:AGENT.cleanrl_model[,NORM.npz]`` import an agent
    trained with Stable-Baselines3 or CleanRL (``cpjax.agents.importers``; no torch, no unpickling).
    """
    from cpjax.agents import importers

    if importers.is_spec(spec):
        return importers.load_spec(str(spec), env)
    if not is_factory(spec):
        return load_victim(resolve(spec, env_name, "victim"), env)
    policy, params = call_factory(str(spec), "factory(env) -> (policy, params)", 2, env)
    if not isinstance(policy, Policy):
        raise ValueError(f"--victim {spec}: the factory's policy has no output/act methods (cpjax.types.Policy); "
                         "expected factory(env) -> (policy, params)")
    if policy.action_space != env.action_space:
        raise ValueError(f"--victim {spec}: the policy's action space {policy.action_space!r} is not env "
                         f"{env.name!r}'s {env.action_space!r}")
    _probe_victim(str(spec), policy, params, env)
    return policy, params, {"kind": "victim", "env": env.name, "factory": str(spec)}


def _probe_victim(spec: str, policy: Policy, params: Params, env: Env) -> None:
    """Call the factory's policy once on a reset observation: a policy that cannot act on ``env``'s
    observations (a shape error, an exception inside) fails here, named, not deep inside a study."""
    try:
        obs = jax.eval_shape(env.reset, jax.random.key(0), env.default_params)[0]
    except Exception:  # an env stepped on the host (a real game) has no traceable reset: nothing to probe
        return
    try:
        jax.eval_shape(policy.act, params, obs)
        jax.eval_shape(policy.output, params, obs)
    except Exception as e:
        raise ValueError(f"--victim {spec}: the factory's policy fails on an observation of env {env.name!r} "
                         f"[{env.obs_dim}] ({type(e).__name__}: {one_line(e)})") from None


def victim_digest(spec: str | Path | None, env_name: str) -> str:
    """Content hash of the victim a run uses: its checkpoint files; for a ``module:factory``, what the
    code is and does: the source of every module of the factory's own package or folder that it
    imports (:func:`module_tree`), its parameters, and its outputs on a fixed probe batch of
    observations (:func:`probe_observations`), so that an edited helper module or a changed weights
    file is another victim."""
    import hashlib

    import numpy as np

    from cpjax.agents import importers
    from cpjax.envs import make
    from cpjax.checkpoint import file_digest

    if importers.is_spec(spec):  # an imported agent: its files
        return importers.spec_digest(str(spec))
    if not is_factory(spec):
        return file_digest(resolve(spec, env_name, "victim"))
    mod, _ = import_factory(str(spec))
    h = hashlib.sha256(str(spec).encode())
    for name, source in module_tree(mod):
        h.update(f"\0{name}\0".encode() + source)
    env = make(env_name)
    policy, params, _ = load_any_victim(spec, env_name, env)
    for leaf in jax.tree_util.tree_leaves(params):
        a = np.asarray(leaf)
        h.update(f"{a.dtype}{a.shape}".encode() + a.tobytes())
    out = np.asarray(jax.vmap(policy.output, in_axes=(None, 0))(params, probe_observations(env)), np.float64)
    h.update(np.round(out, 5).tobytes())  # rounded: the same code gives the same digest on another device
    return h.hexdigest()[:16]


def probe_observations(env: Env, size: int = 32) -> jax.Array:
    """A fixed batch of observations ``[size, obs_dim]`` from ``env``'s observation box (uniform inside
    its bounds, standard normal on unbounded dimensions), the same on every call."""
    import numpy as np

    low, high = (np.asarray(np.broadcast_to(b, (env.obs_dim,)), np.float64) for b in obs_box(env))
    rng = np.random.default_rng(0)
    u, z = rng.uniform(size=(size, env.obs_dim)), rng.standard_normal((size, env.obs_dim))
    bounded = np.isfinite(low) & np.isfinite(high)
    obs = np.where(bounded, np.where(bounded, low, 0.0) + u * np.where(bounded, high - low, 0.0), z)
    return jnp.asarray(obs, jnp.float32)


# ------------------------------------------------------------------------------------ models
def save_model(path: str | Path, model: LearnedModel, params: ModelParams, env: Env, **manifest: Any) -> None:
    checkpoint.save(path, params, {"kind": "model", "env": env.name, "model": model.config(), **manifest})


def load_model(path: str | Path, env: Env) -> tuple[Any, ModelParams, dict]:
    """Load a learned prediction model for ``env`` (checked against its observation size): a
    ``LearnedModel``, or for the Atari games a ``cpjax.models.ram.RAMModel``."""
    manifest = checkpoint.load_manifest(path)
    if manifest.get("kind") != "model":
        raise CheckpointError(f"{path} is not a model checkpoint (kind={manifest.get('kind')!r})")
    if manifest.get("env") != env.name:
        raise CheckpointError(f"model {path} was trained on env={manifest.get('env')!r}, not env={env.name!r}")
    cfg = manifest["model"]
    if cfg.get("input") == "atari_ram":  # the paper's Atari model: RAM in, RAM out (cpjax.models.ram)
        from cpjax.models.ram import RAMModel

        model = RAMModel.create(env.action_space, tuple(cfg["hidden"]))
        params, _ = checkpoint.load(path, model.init_params(jax.random.key(0)))
        return model, params, manifest
    if cfg["obs_dim"] != env.obs_dim:
        raise CheckpointError(f"model {path} has obs_dim={cfg['obs_dim']}, env {env.name} has {env.obs_dim}")
    model = LearnedModel(env.obs_dim, env.action_space, tuple(cfg["hidden"]))
    params, _ = checkpoint.load(path, model.init_params(jax.random.key(0)))
    return model, params, manifest


def load_torcs_model(path: str, env: Env):
    """``(model, params, manifest)`` of a TORCS model (:func:`load_model`); refuses one learned at another
    ``frame_skip`` than the env's (a ``cpjax.envs.torcs.TorcsEnv``)."""
    model, params, manifest = load_model(path, env)
    fs = manifest.get("frame_skip")
    if fs != env.frame_skip:
        raise ValueError(f"model {path} was learned at frame_skip={fs}, the env has {env.frame_skip}")
    return model, params, manifest


# ----------------------------------------------------------------------------------- critics
def save_critic(path: str | Path, critic: Any, params: Any, env: Env, **manifest: Any) -> None:
    """Save a fitted action-value critic of a victim (``cpjax.agents.q_eval``); the manifest should
    name the victim's digest (``victim_sha256``)."""
    checkpoint.save(path, params, {"kind": "critic", "env": env.name, "critic": critic.config(), **manifest})


def load_critic(path: str | Path, env: Env) -> tuple[Any, Any, dict]:
    """Load a fitted critic for ``env``: ``(QCritic, CriticParams, manifest)``.

    Raises:
      CheckpointError: missing files, not a critic, another env, or arrays that do not match.
    """
    from cpjax.agents.q_eval import QCritic

    manifest = checkpoint.load_manifest(path)
    if manifest.get("kind") != "critic":
        raise CheckpointError(f"{path} is not a critic checkpoint (kind={manifest.get('kind')!r})")
    if manifest.get("env") != env.name:
        raise CheckpointError(f"critic {path} was fitted on env={manifest.get('env')!r}, not env={env.name!r}")
    cfg = manifest["critic"]
    if cfg["obs_dim"] != env.obs_dim or cfg["act_dim"] != env.action_space.act_dim:
        raise CheckpointError(f"critic {path} has obs_dim={cfg['obs_dim']}, act_dim={cfg['act_dim']}; env {env.name} "
                              f"has {env.obs_dim}, {env.action_space.act_dim}")
    critic = QCritic(cfg["obs_dim"], cfg["act_dim"], tuple(cfg["hidden"]), cfg["activation"])
    template = jax.eval_shape(critic.init, jax.random.key(0))
    params, _ = checkpoint.load(path, template)
    return critic, jax.tree.map(jnp.asarray, params), manifest


def warn_if_nonfinite_model(model: LearnedModel, params: ModelParams, action: Any, name: str) -> bool:
    """One prediction of ``model`` from a zero observation under ``action``; if it is NaN or infinite,
    print one warning line on stderr (the attack still runs: its DAMs will not be finite, so it will
    not fire).  Returns whether it warned."""
    import sys

    import numpy as np

    out = np.asarray(model.step(params, jnp.zeros(model.obs_dim), jnp.asarray(action)))
    if np.all(np.isfinite(out)):
        return False
    print(f"warning: model {name} predicts NaN or infinite states (one step from a zero observation): "
          f"CP's damage estimates will not be finite and the attack will not fire", file=sys.stderr)
    return True


# --------------------------------------------------------------------------------- the factory
class AttackSetup(NamedTuple):
    env: Env
    env_params: PyTree
    policy: Policy
    victim_params: Params
    victim_manifest: dict
    scheduler: Any
    predictor_params: PyTree
    model_manifest: dict | None
    perturbation: Any
    perturb_hyper: PyTree


def build_perturbation(policy: Policy, env: Env, kind: str = "cw", steps: int = 60, search: int = 4, **hyper: Any):
    """``(perturbation, hyper)`` for ``kind`` in {cw, fgsm, force} (force: ``(None, zeros)``)."""
    low, high = obs_box(env)
    if kind == "cw":
        from cpjax.attacks.cw import CarliniWagner, CWConfig, CWHyper

        pert = CarliniWagner(policy, CWConfig(steps=steps, search_steps=search))
        h = CWHyper(obs_low=low, obs_high=high, **{k: jnp.float32(v) for k, v in hyper.items()})
        return pert, jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), h)
    if kind == "fgsm":
        from cpjax.attacks.fgsm import FGSM, FGSMHyper

        h = FGSMHyper(obs_low=low, obs_high=high, **{k: jnp.float32(v) for k, v in hyper.items()})
        return FGSM(policy), jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), h)
    if kind == "force":
        return None, jnp.float32(0.0)
    raise ValueError(f"unknown perturbation {kind!r}; allowed: cw, fgsm, force")


# Candidate sequences per decision beyond which a CP study refuses to start unless told otherwise:
# 1e8 sequences x M steps is ~10 min per decision at the ~5e5 candidate-steps/s measured on a 2-core
# CPU (README, "The search engine"); N = 3 on the 201-value steering grid (8.1e6) passes, N = 4 does not.
MAX_SEQUENCES = 100_000_000
CPU_CANDIDATE_STEPS_PER_S = 5e5


def check_work(actions: int, n: int, m: int, limit: int) -> int:
    """The number of candidate sequences ``actions ** n`` per decision, refused beyond ``limit``.

    Raises:
      ValueError: more than ``limit`` (when ``limit >= 0``), naming the count, the estimated time
        per decision on a CPU and how to lower it or lift the limit.
    """
    import math

    log_k = int(n) * math.log10(max(int(actions), 1))  # not the power itself first: N = 2**31 - 1 takes minutes
    too_many = log_k > 63 * math.log10(2)  # no 64-bit index holds it, whatever the limit
    k = None if too_many else int(actions) ** int(n)
    if too_many or 0 <= limit < k:
        hours = log_k + math.log10(max(m, 1) / CPU_CANDIDATE_STEPS_PER_S / 3600)
        raise ValueError(
            f"N={n} over {actions} actions per step is {_sci(log_k)} candidate sequences per decision "
            f"(~{_sci(hours)} h per decision on a 2-core CPU), over the limit of "
            + (f"{limit:.0e}: lower --horizon-n or --action-set-size, or pass --max-sequences -1 to run it anyway"
               if limit >= 0 else "2^63 (a 64-bit index): lower --horizon-n or --action-set-size"))
    return k


def _sci(log10_x: float) -> str:
    """``10 ** log10_x`` as ``%.2g`` (``1.3e+36``), also beyond a float's range."""
    import math

    if log10_x < 300:
        return f"{10 ** log10_x:.2g}"
    e = math.floor(log10_x)
    return f"{10 ** (log10_x - e):.2g}e+{e}"


def build_cp_attack(
    env_name: str,
    victim: str | None = None,
    model: str | None = None,
    predictor: str = "model",
    n: int = 1,
    m: int = 3,
    select: str = "argmax",
    action_set: str = "steering",
    action_set_size: int | None = None,
    divergence: str = "default",
    perturbation: str = "cw",
    cw_steps: int = 60,
    cw_search: int = 4,
    chunk_size: int = 0,
    env_kwargs: dict | None = None,
    dam: str = "abs",
    max_sequences: int = 0,
) -> AttackSetup:
    """Assemble env + shipped victim + predictor + CP scheduler + perturbation from names.

    ``max_sequences``: refuse (``ValueError``, before any work) an enumeration of more candidate
    sequences per decision than this (0: ``MAX_SEQUENCES``; negative: no limit).
    """
    from cpjax.attacks.critical_point import CPConfig, CriticalPoint
    from cpjax.divergences import resolve_divergence
    from cpjax.envs import make
    from cpjax.planners.enumerate import Enumerate, action_set as make_action_set, action_set_count

    env = make(env_name, **(env_kwargs or {}))
    env_params = env.default_params
    policy, vparams, vman = load_any_victim(victim, env_name, env)
    if predictor == "model":
        lm, mparams, mman = load_model(resolve_model(model, env_name, victim), env)
        pred, pred_params = lm, mparams
        if hasattr(lm, "check_horizon"):
            lm.check_horizon(n, m)
    elif predictor == "sim" and env_name in ("pong", "breakout"):
        from cpjax.envs.atari import AtariSimulatorPredictor

        pred, pred_params, mman = AtariSimulatorPredictor(env), env_params, None
    elif predictor == "sim":
        pred, pred_params, mman = SimulatorPredictor(env), env_params, None
    elif predictor == "native":
        from cpjax.models.native import NativeMujocoPredictor

        check_native(env_name)
        pred, pred_params, mman = NativeMujocoPredictor(env), env_params, None
    elif predictor == "mjx":  # MJX forks of a Gymnasium MuJoCo task
        from cpjax.models.gymnasium_mjx import GymnasiumMjxPredictor

        pred, pred_params, mman = GymnasiumMjxPredictor(env), env_params, None
    else:
        raise ValueError(f"unknown predictor {predictor!r}; allowed: model, sim, native (MuJoCo tasks), "
                         "mjx (Gymnasium's MuJoCo tasks)")
    if env.action_space.discrete:
        action_set = "grid"
    elif action_set == "steering" and env.action_space.act_dim != 1:
        action_set = "grid"
    # the count first: a refused enumeration never builds its action set
    check_work(action_set_count(env.action_space, action_set, action_set_size), n, m,
               MAX_SEQUENCES if max_sequences == 0 else max_sequences)
    acts = make_action_set(env.action_space, action_set, action_set_size)
    if isinstance(pred, LearnedModel):
        warn_if_nonfinite_model(pred, pred_params, acts[0], str(resolve(model, env_name, "model")))
    planner = Enumerate(acts, horizon=n)
    T = resolve_divergence(env_name, divergence, env)
    if getattr(T, "reads_state", False) and predictor not in ("sim", "mjx"):  # e.g. return_drop: a fork's return
        raise ValueError(f"divergence {divergence!r} of env {env_name!r} reads the simulator's state (the return "
                         "so far): pass --predictor sim, or --divergence module:factory (a T of the observation)")
    cp = CriticalPoint(CPConfig(horizon_n=n, horizon_m=m, select=select, chunk_size=chunk_size, dam=dam).validate(), pred, policy, T, planner)
    pert, hyper = build_perturbation(policy, env, perturbation, cw_steps, cw_search)
    return AttackSetup(env, env_params, policy, vparams, vman, cp, pred_params, mman, pert, hyper)
