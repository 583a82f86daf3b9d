"""One scene of the shot jet: validated scene in, result out."""

from solver.result import SimulationResult
from solver.scene import Scene, SceneError, load_scene
from solver.simulation import simulate

__all__ = ["simulate", "load_scene", "Scene", "SceneError", "SimulationResult"]
