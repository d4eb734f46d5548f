"""Environments: the contract (State, Env) and the catheter navigation task."""

from mjxcath.envs.base import Env, State
from mjxcath.envs.navigation import ENVS, CatheterNavigation, NavConfig, make

__all__ = ["ENVS", "CatheterNavigation", "Env", "NavConfig", "State", "make"]
