"""Synchronous advantage actor-critic (A2C, the synchronous form of Mnih et al. 2016's A3C)."""

from cpjax.agents.a2c.losses import A2CConfig, a2c_objective, make_rmsprop, nstep_returns

__all__ = ["A2CConfig", "a2c_objective", "make_rmsprop", "nstep_returns"]
