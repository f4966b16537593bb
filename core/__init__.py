"""actionbench core: the small, stable API plugins are written against.

Nothing here imports jax, mujoco or brax; those load inside the plugins that need them.
"""

from .action_space import ActionSpace, ActionSpaceParams
from .actuator import Actuator, ActuatorParams
from .backend import Backend, BackendParams, EpisodeSpec
from .errors import ActionbenchError, ConfigError, RegistryError, ResultsError
from .hookspecs import hookimpl
from .params import PluginParams
from .policy import Policy, PolicyParams
from .randomizer import Randomizer, RandomizerParams
from .registry import Registry, get_registry, load_registry
from .task import ResetSample, SceneState, Task, TaskParams
from .types import ArmCommand, ArmState, DynamicsState, GripperState, RobotSpec

__version__ = "0.1.0"

__all__ = [
    "ActionSpace", "ActionSpaceParams", "Actuator", "ActuatorParams", "Backend", "BackendParams",
    "EpisodeSpec", "ActionbenchError", "ConfigError", "RegistryError", "ResultsError", "hookimpl",
    "PluginParams", "Policy", "PolicyParams", "Randomizer", "RandomizerParams", "Registry",
    "get_registry", "load_registry", "ResetSample", "SceneState", "Task", "TaskParams",
    "ArmCommand", "ArmState", "DynamicsState", "GripperState", "RobotSpec", "__version__",
]
