"""ctr_casadi: quasistatic mechanics of concentric tube robots under external loads.

Public API::

    robot = load_robot("three_tube")            # a shipped robot or a .toml path
    sol = solve(robot, alpha=[0, 1, 2], beta=[-0.1, -0.06, -0.03],
                loads=Loads(tip_force=(0.1, 0, 0)))
    sol.tip_position, sol.theta, sol.converged
"""

from .discretisation import Collocation, Shooting
from .errors import ConvergenceError, CTRError, InputError
from .loads import Loads, PointForce
from .robot import Base, Robot, RobotWarning, Section, Tube
from .robot_file import load_robot, parse_robot, robot_to_toml, shipped_robots
from .result import Solution, SolverStats, TipSolution
from .solve import solve, solve_tip
from .batched import solve_tips

__all__ = [
    "Base", "Collocation", "ConvergenceError", "CTRError", "InputError", "Loads", "PointForce",
    "Robot", "RobotWarning", "Section", "Shooting", "Solution", "SolverStats", "TipSolution",
    "Tube", "load_robot", "parse_robot", "robot_to_toml", "shipped_robots", "solve", "solve_tip",
    "solve_tips",
]
__version__ = "0.1.0"
