"""The :class:`Learner` interface and what a learner returns."""

from __future__ import annotations

import abc
import dataclasses
import re
import time
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Union

import numpy as np

from topto.core.errors import InfeasiblePath, LearningError
from topto.core.jerk import AveragedLaw, jerk_limited
from topto.core.problem import PhaseProblem
from topto.core.topp import time_optimal
from topto.core.trajectory import Trajectory

__all__ = ["Learner", "LearnResult", "Progress", "StateValue", "expect_array", "learner_keywords"]

#: ``progress(done, total)``: episodes run so far and the episode cap.
Progress = Callable[[int, int], None]
#: One value of an encoded learner state: an array (any dtype but object) or a JSON scalar.
StateValue = Union[np.ndarray, bool, int, float, str, list]
_STATE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")


@dataclass(frozen=True, eq=False)
class LearnResult:
    """The outcome of one call to :meth:`Learner.learn`.

    Attributes:
        learner: Registry name of the learner.
        path: Velocity index of the trajectory at each column, shape ``(N,)``.
        T: Trajectory time on the grid [s].
        status: ``converged``, ``episode-cap``, ``stalled`` or ``solved`` (dp).
        episodes: Episodes run (0 for dp).
        learn_s: Wall time of learning [s].
        first_success_episode: 1-based episode of the first success (None if none).
        first_success_s: Wall time to the first success [s] (None if none).
        history: ``(K, 2)`` array of (episode, T [s]) of successful episodes.
        stall_resets: Times the start-state stall guard reset Q (0 if never).
        successes: Successful episodes (``history`` keeps the first million).
        state: The learner's own state, passed back to continue learning.
        refined_s, refined_sd: The time law that replaced the grid's (a continuous solve on the
            problem's constraints, :func:`~topto.core.topp.time_optimal`): columns [-] and ṡ [1/s];
            None when the grid's time law is the one to run. ``T`` is then the refined one's.
        window: The law is run averaged over this window in time [s] (0: as it is), which keeps
            it within jerk limits (:func:`~topto.core.jerk.jerk_limited`; a slowing it needed is in
            ``refined_sd``); ``T`` is then the averaged law's.
    """

    learner: str
    path: np.ndarray
    T: float
    status: str
    episodes: int = 0
    learn_s: float = 0.0
    first_success_episode: int | None = None
    first_success_s: float | None = None
    history: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    stall_resets: int = 0
    successes: int = 0
    state: Any = None
    refined_s: np.ndarray | None = None
    refined_sd: np.ndarray | None = None
    window: float = 0.0

    @property
    def converged(self) -> bool:
        return self.status in ("converged", "solved")

    @property
    def cap_hit(self) -> bool:
        return self.status == "episode-cap"

    def trajectory(self, problem: PhaseProblem, path) -> Trajectory:
        """The learnt time law on ``path`` (the refined one, if any; averaged over ``window``).

        Raises:
            LearningError: the law does not start and end at the problem's boundary velocities
                (a learner's or a constraint set's law that ignored them).
        """
        if self.refined_s is not None and self.refined_sd is not None:
            law = Trajectory(path, self.refined_s, self.refined_sd)
        else:
            law = Trajectory(path, problem.grid.s, problem.grid.sd[self.path])
        law = AveragedLaw.of(law, self.window) if self.window > 0.0 else law
        ends = (float(law.sd[0]), float(law.sd[-1]))
        if not np.allclose(ends, problem.boundary, rtol=1e-9, atol=1e-12):
            raise LearningError(f"the time law of {self.learner} runs from ṡ = {ends[0]:g} to {ends[1]:g} /s, not "
                                f"between the boundary velocities {problem.boundary[0]:g} and "
                                f"{problem.boundary[1]:g} /s")
        return law

    def jerk_limited(self, problem: PhaseProblem, path, jerk, constraints=None, hold: bool = False) -> "LearnResult":
        """This result run averaged over the shortest window (and slowed as little as needed) that
        keeps its law within the per-joint ``jerk`` limits [rad/s³] and ``constraints``' rows
        (:func:`~topto.core.jerk.jerk_limited`); itself when it already is or ``jerk`` is None; its
        time counts in ``learn_s``. A refined law, and a grid law with ``hold`` (no marking update
        maps the samples to its columns), has its peaks of ṡ held where that shortens the window."""
        if self.window > 0.0 or jerk is None:
            return self
        t0 = time.perf_counter()
        plan = self.trajectory(problem, path)
        # A grid law keeps its columns where a marking update maps the samples to them: no held peaks.
        law = jerk_limited(plan, jerk, constraints, clip=hold or self.refined_s is not None)
        assert law.plan is not None
        return dataclasses.replace(self, refined_s=law.plan.s, refined_sd=law.plan.sd, window=law.window,
                                   T=law.duration,
                                   learn_s=self.learn_s + time.perf_counter() - t0)


    @classmethod
    def between_boundaries(cls, problem: PhaseProblem, path, learner: str) -> "LearnResult":
        """Step 1 of a problem with a moving boundary (:attr:`~topto.core.problem.PhaseProblem.boundary`):
        a grid path runs from rest to rest, so the law is the continuous solve on the problem's
        kinematic rows (:meth:`refined`), status ``solved``, by ``learner`` (its name); its grid
        path is the row nearest the law at each column (what figures draw).

        Raises:
            InfeasiblePath: the limits cannot keep the start velocity or reach the end one.
        """
        t0 = time.perf_counter()
        grid = problem.grid
        try:
            solved = cls(learner, np.zeros(grid.shape[0], np.int64), 0.0, "solved").refined(problem, path)
        except InfeasiblePath as exc:
            raise InfeasiblePath(f"step 1, on the kinematic limits: {exc}") from None
        assert solved.refined_s is not None and solved.refined_sd is not None
        nearest = np.interp(grid.s, solved.refined_s, solved.refined_sd) / max(float(grid.sd[-1]), 1e-300)
        rows = np.clip(np.rint(nearest * (grid.shape[1] - 1)), 0, grid.shape[1] - 1).astype(np.int64)
        return dataclasses.replace(solved, path=rows, learn_s=time.perf_counter() - t0)

    def refined(self, problem: PhaseProblem, path) -> "LearnResult":
        """This result with the continuous time-optimal solve on ``problem``'s constraints (unchanged
        when the problem does not know them), :func:`~topto.core.topp.time_optimal`, or the time
        law the constraint set plans itself (its ``time_law(path)``, as the torque map's smoothed
        plans); its time is counted in ``learn_s`` (it is part of relearning)."""
        if problem.constraints is None:
            return self
        t0 = time.perf_counter()
        # A constraint set may plan its own time law on its rows (an update's smoothed plan).
        own = getattr(problem.constraints, "time_law", None)
        law = own(path) if callable(own) else time_optimal(problem.constraints, path, boundary=problem.boundary)
        # An averaged law (jerk limits) is kept as its plan and window: exactly the law to run.
        window = law.window if isinstance(law, AveragedLaw) else 0.0
        law_s, law_sd = (law.plan.s, law.plan.sd) if isinstance(law, AveragedLaw) and law.plan else (law.s, law.sd)
        return dataclasses.replace(self, refined_s=law_s, refined_sd=law_sd, T=law.duration, window=window,
                                   learn_s=self.learn_s + time.perf_counter() - t0)


class Learner(abc.ABC):
    """Finds a minimum-time grid path from (0, 0) to (N−1, 0).

    A learner never sees a dynamic model: only the action ranges (kinematics)
    and which states are feasible. Implementations set ``name``.
    """

    #: Registry name.
    name: str = "learner"
    #: The learner takes ``seed`` (topto passes ``--seed``).
    seeded: ClassVar[bool] = False
    #: The learner takes ``max_episodes`` (topto passes ``--episodes``).
    episode_cap: ClassVar[bool] = False

    @abc.abstractmethod
    def learn(self, problem: PhaseProblem, *, state: Any = None,
              progress: Progress | None = None) -> LearnResult:
        """Learn on ``problem``.

        Args:
            problem: The grid problem (its ``feasible`` mask includes marked states).
            state: ``LearnResult.state`` of an earlier call on the same grid, to
                continue from it (the paper's "specialised Q"); None starts afresh.
            progress: Optional callback ``progress(done, total)``.
        """

    def params(self) -> dict:
        """JSON-ready hyper-parameters, written to ``summary.json``."""
        return {}

    # -- state codec: how a run directory keeps ``LearnResult.state`` (arrays, JSON) ---------
    #: The dataclass of this learner's state, rebuilt by the default :meth:`decode_state`
    #: from its fields (None: the state is None or a dict of arrays and JSON scalars).
    state_type: type | None = None

    def encode_state(self, state: Any) -> dict[str, StateValue]:
        """``state`` as named values that a checkpoint stores as plain arrays and JSON.

        Each value is a NumPy array of a plain dtype (numbers, bool, fixed-length
        strings; never ``object``), kept bit for bit in an ``.npz``, or a JSON scalar
        (bool, int, float, str, or a list of them), kept in the checkpoint's JSON.
        Names: letters, digits, ``_ . -``. A value None is left out (the field takes
        its default when decoded). The default handles ``None`` (→ ``{}``), a dict of
        such values, and an instance of :attr:`state_type`, a dataclass (its fields).

        Raises:
            TypeError: the state cannot be encoded. The run still goes on and is
                recorded; only resuming it from its checkpoint is refused.
        """
        if state is None:
            return {}
        if self.state_type is not None and type(state) is self.state_type and dataclasses.is_dataclass(state):
            items = {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
        elif isinstance(state, dict):
            items = dict(state)
        else:
            raise TypeError(f"a {type(state).__name__} (learner '{self.name}' has no codec for it)")
        return {_state_name(k): _state_value(k, v) for k, v in items.items() if v is not None}

    def decode_state(self, arrays: dict[str, StateValue]) -> Any:
        """The state that :meth:`encode_state` turned into ``arrays`` (its inverse).

        ``arrays`` comes from a file, which anyone may have written: a learner checks
        dtypes, shapes and index ranges here before its kernels use them. The default
        rebuilds :attr:`state_type` from its fields (names checked, values not: a
        learner whose kernels index with them overrides this and checks them), and
        otherwise returns the dict itself (None for an empty one).

        Raises:
            ValueError: the values do not make a state of this learner.
        """
        arrays = dict(arrays)
        if self.state_type is None:
            return arrays or None
        names = {f.name: f for f in dataclasses.fields(self.state_type)}
        unknown = sorted(set(arrays) - set(names))
        missing = sorted(n for n, f in names.items() if n not in arrays and f.default is dataclasses.MISSING
                         and f.default_factory is dataclasses.MISSING)
        if unknown or missing:
            raise ValueError(f"not a {self.name} state (unknown: {', '.join(unknown) or '-'}; "
                             f"missing: {', '.join(missing) or '-'})")
        return self.state_type(**arrays)


def _state_name(name) -> str:
    if not isinstance(name, str) or not _STATE_NAME.fullmatch(name):
        raise TypeError(f"state name {name!r} is not letters, digits and _ . - (at most 100)")
    return name


def _state_value(name: str, value) -> StateValue:
    """``value`` if a checkpoint can keep it exactly as plain data; TypeError otherwise."""
    if isinstance(value, np.generic):
        value = np.asarray(value)
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise TypeError(f"state value '{name}' is an array of Python objects")
        return value
    if isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        items = [v.item() if isinstance(v, np.generic) else v for v in value]
        if all(isinstance(v, (bool, int, float, str)) for v in items):
            return items
    raise TypeError(f"state value '{name}' is a {type(value).__name__}, not an array or a JSON scalar")


def expect_array(value, name: str, dtype, shape: tuple | None = None, learner: str = "learner") -> np.ndarray:
    """``value`` if it is an array of ``dtype`` and ``shape`` (None entries: any size); else ValueError.

    For :meth:`Learner.decode_state`: a state read from a file is checked before a kernel
    indexes with it.
    """
    ok = isinstance(value, np.ndarray) and value.dtype == np.dtype(dtype)
    if ok and shape is not None:
        ok = value.ndim == len(shape) and all(w is None or w == v for w, v in zip(shape, value.shape, strict=False))
    if not ok:
        got = (f"{value.dtype} array of shape {value.shape}" if isinstance(value, np.ndarray)
               else type(value).__name__)
        want = "" if shape is None else f" of shape ({', '.join('*' if w is None else str(w) for w in shape)})"
        raise ValueError(f"{learner} state: '{name}' is a {got}, not a {np.dtype(dtype)} array{want}")
    return value


def learner_keywords(factory, seed: int, max_episodes: int | None = None) -> dict:
    """The keywords topto passes a learner factory: ``seed`` and ``max_episodes`` where a
    :class:`Learner` subclass declares them (``seeded``, ``episode_cap``); both to a plain
    function (``max_episodes`` only when given)."""
    declared = isinstance(factory, type) and issubclass(factory, Learner)
    keywords = {"seed": seed} if not declared or factory.seeded else {}
    if max_episodes is not None and (not declared or factory.episode_cap):
        keywords["max_episodes"] = max_episodes
    return keywords
