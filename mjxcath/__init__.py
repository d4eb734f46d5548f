"""mjxcath: GPU-vectorised catheter navigation (push/pull + rotate) in MuJoCo MJX."""

from mjxcath.catheter import CATHETER_PRESETS, CatheterConfig, cathsim, tiny
from mjxcath.envs import CatheterNavigation, Env, NavConfig, State, make
from mjxcath.numpy_policy import NumpyPolicy
from mjxcath.phantoms import Phantom, WallGeoms, get_phantom, list_phantoms, register_phantom
from mjxcath.physics import PHYSICS_PRESETS, PhysicsConfig, UnsupportedOptionError, get_physics
from mjxcath.presets import SIM_PRESETS, TRAINING_DEFAULT, get_sim_preset
from mjxcath.scene import Scene, build_scene

__version__ = "0.1.0"

__all__ = [
    "CATHETER_PRESETS",
    "PHYSICS_PRESETS",
    "CatheterConfig",
    "CatheterNavigation",
    "NumpyPolicy",
    "SIM_PRESETS",
    "TRAINING_DEFAULT",
    "get_sim_preset",
    "Env",
    "NavConfig",
    "Phantom",
    "PhysicsConfig",
    "Scene",
    "State",
    "UnsupportedOptionError",
    "WallGeoms",
    "build_scene",
    "cathsim",
    "get_phantom",
    "get_physics",
    "list_phantoms",
    "make",
    "register_phantom",
    "tiny",
]
