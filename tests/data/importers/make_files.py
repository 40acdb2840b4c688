"""Make the importer test files with the real libraries (needs torch, stable-baselines3, gymnasium).

Not run in CI (CI has no torch): it wrote the files in this folder once, and tests/test_importers.py
only reads them.  Every agent is made by Stable-Baselines3 itself, or is CleanRL's own network class
(copied below from CleanRL's scripts) saved with ``torch.save(agent.state_dict())`` as CleanRL does;
every reference output is what that library computed.

    python -m venv /tmp/sb3 && /tmp/sb3/bin/pip install torch stable-baselines3 gymnasium
    /tmp/sb3/bin/python tests/data/importers/make_files.py

Files (``NAME.zip`` / ``NAME.cleanrl_model`` with ``NAME.npz`` references: ``obs`` and the outputs):
  sb3_ppo_cartpole      PPO MlpPolicy, CartPole-v1 (categorical): ``logits``, ``action`` (predict)
  sb3_dqn_cartpole      DQN MlpPolicy, CartPole-v1: ``q`` and ``action``
  sb3_ppo_pendulum      PPO MlpPolicy on VecNormalize(Pendulum-v1) (Gaussian) + its
                        ``sb3_ppo_pendulum_vecnormalize.pkl``: ``mean``, ``log_std`` and ``action`` of raw obs
  sb3_a2c_pendulum      A2C MlpPolicy, Pendulum-v1, ReLU (policy_kwargs given): ``mean``, ``log_std``, ``action``
  sb3_td3_pendulum      TD3 MlpPolicy [64, 64], Pendulum-v1 (deterministic): ``tanh`` (actor) and ``action``
  sb3_sac_pendulum      SAC MlpPolicy [64, 64], Pendulum-v1 (deterministic action): ``tanh`` and ``action``
  sb3_dqn_cnn           DQN CnnPolicy (NatureCNN, features_dim 8) on the same frames, untrained: ``q``, ``action``
  sb3_td3_driving       TD3 MlpPolicy [32, 32] shaped for cpjax's driving env, untrained: ``tanh``, ``action``
  sb3_ppo_cnn           PPO CnnPolicy (NatureCNN, features_dim 32 to stay small) on 84x84x4 uint8 frames,
                        untrained: ``logits``, ``action``; obs in SB3's channel-first layout [4, 84, 84]
  cleanrl_ppo_continuous   ppo_continuous_action.py's Agent (Pendulum sizes): ``mean``, ``log_std``
  cleanrl_ppo_cartpole     ppo.py's Agent (CartPole sizes): ``logits``
  cleanrl_td3              td3_continuous_action.py's Actor (+ QNetwork, saved as CleanRL does, a tuple): ``action``
  cleanrl_ppo_atari        ppo_atari.py's Agent, hidden 512 -> 32 to stay small: ``logits`` of [4, 84, 84] frames
  cleanrl_wrong_arch       a state_dict of a network no importer knows (a refusal test)
"""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
from stable_baselines3 import A2C, DQN, PPO, SAC, TD3
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

HERE = Path(__file__).parent
torch.set_num_threads(1)
torch.manual_seed(0)
RNG = np.random.default_rng(0)


def t(x):
    return torch.as_tensor(np.asarray(x, np.float32))


def env_obs(env_id, n=16, seed=0):
    """n observations of random play (the states a victim meets), then 4 wider random ones."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    out += list(RNG.normal(0, 2, (4, env.observation_space.shape[0])))
    return np.asarray(out, np.float32)


def save_refs(name, **arrays):
    np.savez_compressed(HERE / f"{name}.npz", **{k: np.asarray(v) for k, v in arrays.items()})


@torch.no_grad()
def actor_critic_refs(model, obs_policy, obs_raw, name):
    """PPO/A2C: the distribution's parameters (by SB3's own modules) and predict's action."""
    pol = model.policy
    x = t(obs_policy)
    latent = pol.mlp_extractor.forward_actor(pol.extract_features(x, pol.pi_features_extractor))
    head = pol.action_net(latent).numpy()
    action = model.predict(obs_policy, deterministic=True)[0]
    if isinstance(model.action_space, gym.spaces.Discrete):
        save_refs(name, obs=obs_raw, logits=head, action=action)
    else:
        log_std = pol.get_distribution(x).distribution.stddev.log().numpy()
        save_refs(name, obs=obs_raw, mean=head, log_std=log_std, action=action)


def sb3_files():
    obs = env_obs("CartPole-v1")
    m = PPO("MlpPolicy", "CartPole-v1", n_steps=256, batch_size=64, n_epochs=4, seed=0, device="cpu")
    m.learn(20_000)
    m.save(HERE / "sb3_ppo_cartpole.zip")
    actor_critic_refs(m, obs, obs, "sb3_ppo_cartpole")

    m = DQN("MlpPolicy", "CartPole-v1", learning_starts=200, buffer_size=2000, seed=0, device="cpu",
            policy_kwargs=dict(net_arch=[32, 32]))
    m.learn(2_000)
    m.save(HERE / "sb3_dqn_cartpole.zip")
    with torch.no_grad():
        save_refs("sb3_dqn_cartpole", obs=obs, q=m.policy.q_net(t(obs)).numpy(),
                  action=m.predict(obs, deterministic=True)[0])

    obs = env_obs("Pendulum-v1")
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), norm_obs=True, norm_reward=True, clip_obs=5.0)
    m = PPO("MlpPolicy", venv, n_steps=256, batch_size=64, n_epochs=4, seed=0, device="cpu")
    m.learn(4_000)
    m.save(HERE / "sb3_ppo_pendulum.zip")
    venv.save(HERE / "sb3_ppo_pendulum_vecnormalize.pkl")
    actor_critic_refs(m, venv.normalize_obs(obs), obs, "sb3_ppo_pendulum")

    m = A2C("MlpPolicy", "Pendulum-v1", seed=0, device="cpu",
            policy_kwargs=dict(activation_fn=nn.ReLU, net_arch=dict(pi=[32, 32], vf=[32])))
    m.learn(2_000)
    m.save(HERE / "sb3_a2c_pendulum.zip")
    actor_critic_refs(m, obs, obs, "sb3_a2c_pendulum")

    for algo, name in ((TD3, "sb3_td3_pendulum"), (SAC, "sb3_sac_pendulum")):
        m = algo("MlpPolicy", "Pendulum-v1", learning_starts=200, buffer_size=2000, seed=0, device="cpu",
                 policy_kwargs=dict(net_arch=[64, 64]))
        m.learn(1_000)
        m.save(HERE / f"{name}.zip")
        with torch.no_grad():
            squashed = m.policy.actor(t(obs)) if algo is TD3 else m.policy.actor(t(obs), deterministic=True)
        save_refs(name, obs=obs, tanh=squashed.numpy(), action=m.predict(obs, deterministic=True)[0])

    m = PPO("CnnPolicy", Frames(), seed=0, device="cpu", policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=32)))
    frames = RNG.integers(0, 256, (4, 4, 84, 84), dtype=np.uint8)  # channel-first, as SB3's policy sees them
    with torch.no_grad():
        pol = m.policy
        x = pol.obs_to_tensor(frames)[0]
        logits = pol.action_net(pol.mlp_extractor.forward_actor(pol.extract_features(x, pol.pi_features_extractor)))
    m.save(HERE / "sb3_ppo_cnn.zip")
    save_refs("sb3_ppo_cnn", obs=frames, logits=logits.numpy(), action=m.predict(frames, deterministic=True)[0])


class Frames(gym.Env):
    """Random 84x84x4 uint8 frames (SB3 builds a CnnPolicy for them; nothing is learnt)."""

    observation_space = gym.spaces.Box(0, 255, (84, 84, 4), np.uint8)
    action_space = gym.spaces.Discrete(4)

    def reset(self, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, a):
        return self.observation_space.sample(), 0.0, False, False, {}


def sb3_dqn_cnn_file():
    m = DQN("CnnPolicy", Frames(), seed=0, device="cpu", buffer_size=10,
            policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8)))
    frames = RNG.integers(0, 256, (2, 4, 84, 84), dtype=np.uint8)
    with torch.no_grad():
        q = m.policy.q_net(m.policy.obs_to_tensor(frames)[0]).numpy()
    m.save(HERE / "sb3_dqn_cnn.zip")
    save_refs("sb3_dqn_cnn", obs=frames, q=q, action=m.predict(frames, deterministic=True)[0])


def sb3_driving_file():
    """An (untrained) SB3 TD3 agent shaped for cpjax's ``driving`` env (23 observations, steering in
    [-1, 1]): the --victim sb3: route through the CLI's attack factory."""

    class Driving(gym.Env):
        observation_space = gym.spaces.Box(-np.pi / 2, np.pi / 2, (23,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

        def reset(self, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, a):
            return self.observation_space.sample(), 0.0, False, False, {}

    m = TD3("MlpPolicy", Driving(), seed=0, device="cpu", buffer_size=10, policy_kwargs=dict(net_arch=[32, 32]))
    obs = RNG.uniform(-1, 1, (8, 23)).astype(np.float32)
    with torch.no_grad():
        squashed = m.policy.actor(t(obs)).numpy()
    m.save(HERE / "sb3_td3_driving.zip")
    save_refs("sb3_td3_driving", obs=obs, tanh=squashed, action=m.predict(obs, deterministic=True)[0])


# ----------------------------------------------------------------- CleanRL's networks, as in its scripts
def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class ContinuousAgent(nn.Module):  # cleanrl/ppo_continuous_action.py
    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.critic = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                    nn.Tanh(), layer_init(nn.Linear(64, 1), std=1.0))
        self.actor_mean = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                        nn.Tanh(), layer_init(nn.Linear(64, act_dim), std=0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))


class DiscreteAgent(nn.Module):  # cleanrl/ppo.py
    def __init__(self, obs_dim, n):
        super().__init__()
        self.critic = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                    nn.Tanh(), layer_init(nn.Linear(64, 1), std=1.0))
        self.actor = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                   nn.Tanh(), layer_init(nn.Linear(64, n), std=0.01))


class Actor(nn.Module):  # cleanrl/td3_continuous_action.py
    def __init__(self, obs_dim, act_dim, low, high):
        super().__init__()
        self.fc1, self.fc2, self.fc_mu = nn.Linear(obs_dim, 256), nn.Linear(256, 256), nn.Linear(256, act_dim)
        self.register_buffer("action_scale", torch.tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor((high + low) / 2.0, dtype=torch.float32))

    def forward(self, x):
        x = torch.relu(self.fc2(torch.relu(self.fc1(x))))
        return torch.tanh(self.fc_mu(x)) * self.action_scale + self.action_bias


class QNetwork(nn.Module):  # cleanrl/td3_continuous_action.py
    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.fc1, self.fc2, self.fc3 = nn.Linear(obs_dim + act_dim, 256), nn.Linear(256, 256), nn.Linear(256, 1)


class AtariAgent(nn.Module):  # cleanrl/ppo_atari.py (hidden 512 in CleanRL; 32 here to keep the file small)
    def __init__(self, n, hidden=32):
        super().__init__()
        self.network = nn.Sequential(
            layer_init(nn.Conv2d(4, 32, 8, stride=4)), nn.ReLU(),
            layer_init(nn.Conv2d(32, 64, 4, stride=2)), nn.ReLU(),
            layer_init(nn.Conv2d(64, 64, 3, stride=1)), nn.ReLU(),
            nn.Flatten(), layer_init(nn.Linear(64 * 7 * 7, hidden)), nn.ReLU())
        self.actor = layer_init(nn.Linear(hidden, n), std=0.01)
        self.critic = layer_init(nn.Linear(hidden, 1), std=1)


def trained_like(module, *heads):
    """Untrained CleanRL heads are initialised at std 0.01 (outputs ~1e-3): give them full scale so the
    reference outputs are O(1), as a trained agent's are."""
    for h in heads:
        layer_init(h, std=1.0, bias_const=0.1)
    return module


@torch.no_grad()
def cleanrl_files():
    obs = env_obs("Pendulum-v1")
    agent = ContinuousAgent(3, 1)
    trained_like(agent, agent.actor_mean[4])
    agent.actor_logstd.data[:] = torch.tensor([[-0.7]])
    torch.save(agent.state_dict(), HERE / "cleanrl_ppo_continuous.cleanrl_model")
    save_refs("cleanrl_ppo_continuous", obs=obs, mean=agent.actor_mean(t(obs)).numpy(),
              log_std=agent.actor_logstd.expand(len(obs), -1).numpy())

    obs = env_obs("CartPole-v1")
    agent = DiscreteAgent(4, 2)
    trained_like(agent, agent.actor[4])
    torch.save(agent.state_dict(), HERE / "cleanrl_ppo_cartpole.cleanrl_model")
    save_refs("cleanrl_ppo_cartpole", obs=obs, logits=agent.actor(t(obs)).numpy())

    obs = env_obs("Pendulum-v1")
    actor, qf1 = Actor(3, 1, np.array([-2.0]), np.array([2.0])), QNetwork(3, 1)
    torch.save((actor.state_dict(), qf1.state_dict()), HERE / "cleanrl_td3.cleanrl_model")
    save_refs("cleanrl_td3", obs=obs, action=actor(t(obs)).numpy())

    agent = AtariAgent(6)
    trained_like(agent, agent.actor)
    frames = RNG.integers(0, 256, (4, 4, 84, 84), dtype=np.uint8)
    logits = agent.actor(agent.network(t(frames) / 255.0))
    torch.save(agent.state_dict(), HERE / "cleanrl_ppo_atari.cleanrl_model")
    save_refs("cleanrl_ppo_atari", obs=frames, logits=logits.numpy())

    torch.save(nn.LSTM(4, 8).state_dict(), HERE / "cleanrl_wrong_arch.cleanrl_model")


if __name__ == "__main__":
    import sys

    makers = {"sb3": sb3_files, "sb3_driving": sb3_driving_file, "sb3_dqn_cnn": sb3_dqn_cnn_file,
              "cleanrl": cleanrl_files}
    for which in sys.argv[1:] or makers:  # e.g. `make_files.py sb3_driving` remakes those files only
        makers[which]()
    sizes = {p.name: p.stat().st_size for p in sorted(HERE.iterdir()) if p.suffix != ".py"}
    print(json.dumps(sizes, indent=1), sum(sizes.values()))
