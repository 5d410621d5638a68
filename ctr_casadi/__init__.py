"""ctr_casadi: quasistatic mechanics of concentric tube robots under external loads.

Public API::

    robot = load_robot("three_tube")            # a shipped robot or a .toml path
    sol = solve(robot, alpha=[0, 1, 2], beta=[-0.1, -0.06, -0.03],
                loads=Loads(tip_force=(0.1, 0, 0)))
    sol.tip_position, sol.theta, sol.converged
"""

from .backend.nlp import IpoptOptions
from .backend.settings import BackendSettings, configure
from .description.errors import ConvergenceError, CTRError, InputError
from .description.loads import Loads, PointForce
from .description.robot import Base, Robot, RobotWarning, Section, Tube
from .description.robot_file import load_robot, parse_robot, robot_to_toml, shipped_robots
from .discretisation.strategies import Collocation, Shooting
from .solvers.rows import solve_tips
from .solvers.result import Solution, SolverStats, Status, TipSolution
from .solvers.solve import solve, solve_tip

__all__ = [
    "BackendSettings", "Base", "Collocation", "ConvergenceError", "CTRError", "InputError",
    "IpoptOptions", "Loads", "PointForce", "Robot", "RobotWarning", "Section", "Shooting",
    "Solution", "SolverStats", "Status", "TipSolution", "Tube", "configure", "load_robot", "parse_robot",
    "robot_to_toml", "shipped_robots", "solve", "solve_tip", "solve_tips",
]
__version__ = "0.1.0"
