"""Every knob of the cooperative-carry task (:class:`CarryConfig`) and the valid values of its
choices, importable without torch, MuJoCo or dm_control (configs are read and checked before any
of them loads).
"""

from __future__ import annotations

import dataclasses
import math

from marl_manip.checks import is_int

__all__ = [
    "ACTION_SETS",
    "ARM_KINDS",
    "CarryConfig",
    "DYNAMICS",
    "OBSERVATIONS",
    "REWARD_STRUCTURES",
    "TARGETS",
]

ARM_KINDS: tuple[str, ...] = ("sawyer", "sawyer_menagerie", "planar3")
"""The valid ``kind`` values of :func:`~marl_manip.envs.robots.make_arm`."""
DYNAMICS = ("kinematic", "dynamic")
ACTION_SETS = ("single_joint", "factored")
TARGETS = ("fixed", "random")
#: What the common state holds: the paper's ``(q, p)``, or that plus the servo state (dynamic).
OBSERVATIONS = ("paper", "servo")
REWARD_STRUCTURES = ("rs1", "rs2")


@dataclasses.dataclass(frozen=True)
class CarryConfig:
    """Every knob of the task. Units: metres, radians, seconds.

    Attributes:
        n_agents: number of arms ``N`` (>= 2).
        robot: ``"sawyer"`` (built-in), ``"sawyer_menagerie"`` (local Menagerie model) or
            ``"planar3"``.
        dynamics: ``"kinematic"`` (paper: ``q' = clip(q + Delta a Delta t + eps)``, positions by
            forward kinematics) or ``"dynamic"`` (MuJoCo simulation, position servos, object welded
            to the hands).
        actions: ``"single_joint"`` (``2J + 1`` actions) or ``"factored"`` (``3^|action_joints|``).
        action_joints: joint subset for ``"factored"`` (default: all joints).
        delta: joint speed ``|Delta a|`` of an action (rad/s).
        dt: control period ``Delta t`` (s); one action moves a joint by ``delta * dt``.
        noise_std: ``sigma`` of the per-joint Gaussian noise ``eps`` (rad), 0 allowed.
        substeps: MuJoCo steps per control step in ``"dynamic"`` mode (physics timestep
            ``dt / substeps``).
        target: ``"fixed"`` or ``"random"`` (goal-conditioned: the targets join the observation).
        observation: ``"paper"`` (the state ``(q, p)``, the paper's) or ``"servo"`` (adds, per
            joint, the servo's lag ``q_ref - q`` and the joint velocity times ``dt``, both in rad:
            under position servos ``(q, p)`` alone is not Markov, the joints keep moving toward
            references they lag by several steps' moves). The kinematic model has no servo state:
            there both are 0.
        reward: ``"rs1"`` (eq. 1) or ``"rs2"`` (eq. 2).
        kappa: posture weight ``kappa`` of RS-2, and ``sum_k kappa_k`` of RS-1.
        kappas: per-robot RS-1 weights (default ``kappa / N`` each).
        pos_tol: success needs every ``||p^k - p^k_target||_1 <= pos_tol`` (m) ...
        ang_tol: ... and the posture angle ``<= ang_tol`` (rad).
        horizon: steps before truncation.
        init_noise: initial joints are ``home + U(-init_noise, init_noise)`` per joint (rad).
        physics_threads: threads stepping the MuJoCo instances in ``"dynamic"`` mode (``None``: the
            cores this process may use). Results do not depend on it.
    """

    n_agents: int = 2
    robot: str = "sawyer"
    dynamics: str = "kinematic"
    actions: str = "single_joint"
    action_joints: tuple[int, ...] | None = None
    delta: float = 1.0
    dt: float = 0.04
    noise_std: float = 0.002
    substeps: int = 20
    target: str = "fixed"
    observation: str = "paper"
    reward: str = "rs1"
    kappa: float = 0.2
    kappas: tuple[float, ...] | None = None
    pos_tol: float = 0.05
    ang_tol: float = 0.1
    horizon: int = 100
    init_noise: float = 0.05
    physics_threads: int | None = None

    def __post_init__(self) -> None:
        choices = {
            "robot": (self.robot, ARM_KINDS),
            "dynamics": (self.dynamics, DYNAMICS),
            "actions": (self.actions, ACTION_SETS),
            "target": (self.target, TARGETS),
            "observation": (self.observation, OBSERVATIONS),
            "reward": (self.reward, REWARD_STRUCTURES),
        }
        for key, (value, valid) in choices.items():
            if value not in valid:
                raise ValueError(f"unknown {key} {value!r}; expected one of {valid}")
        if not is_int(self.n_agents) or self.n_agents < 2:
            raise ValueError(f"n_agents must be an int >= 2, got {self.n_agents!r}")
        positive = {
            "delta": self.delta,
            "dt": self.dt,
            "kappa": self.kappa,
            "pos_tol": self.pos_tol,
            "ang_tol": self.ang_tol,
        }
        for key, value in positive.items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{key} must be a finite number > 0, got {value!r}")
        for key, value in {"noise_std": self.noise_std, "init_noise": self.init_noise}.items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{key} must be a finite number >= 0, got {value!r}")
        threads = {} if self.physics_threads is None else {"physics_threads": self.physics_threads}
        for key, value in {"horizon": self.horizon, "substeps": self.substeps, **threads}.items():
            if not is_int(value) or value < 1:
                raise ValueError(f"{key} must be an int >= 1, got {value!r}")
        if self.kappas is not None:
            if len(self.kappas) != self.n_agents:
                raise ValueError(
                    f"kappas needs {self.n_agents} values (one per robot), got {self.kappas}"
                )
            if not all(isinstance(k, int | float) and k > 0 for k in self.kappas):
                raise ValueError(f"every kappa must be > 0, got {list(self.kappas)}")
            if not math.isclose(sum(self.kappas), self.kappa, rel_tol=1e-9, abs_tol=1e-12):
                raise ValueError(
                    f"kappas {self.kappas} must sum to kappa={self.kappa} "
                    "(paper: kappa_1 + kappa_2 = kappa)"
                )
        if self.action_joints is not None and self.actions != "factored":
            raise ValueError("action_joints only applies to actions='factored'")
