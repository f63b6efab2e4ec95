"""Type stubs of the Rust extension module ``coordinated_rl._core``."""

from os import PathLike
from typing import Sequence, Union, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "_restore_plan",
    "_restore_simulator",
    "_restore_qfunction",
    "Basis",
    "CoordinationGraph",
    "EliminationPlan",
    "LocalPolicy",
    "Simulator",
    "QFunction",
    "evaluate",
    "evaluate_foreign",
    "exact",
    "train",
    "train_foreign",
    "train_local",
    "__version__",
]

__version__: str

# A factor table: an array shaped like the scope's cardinalities (or flat), declared scope order.
_Table = npt.ArrayLike
# Every factor's table: one per factor, or one packed array (factor after factor).
_Tables = Union[Sequence[_Table], npt.ArrayLike]
_IntArray = npt.NDArray[np.int64]
_FloatArray = npt.NDArray[np.float64]
# A state as a Q-function reads it: integer values (a basis without real inputs), the real
# observation (real inputs only), or the pair (discrete, real).
_State = Union[npt.ArrayLike, tuple[npt.ArrayLike, npt.ArrayLike]]

@final
class CoordinationGraph:
    """Variables with cardinalities and factors over scopes; the objective is their sum.

    Tables are row-major over each scope in declared order; entries finite or -inf. Real
    dtypes are converted to float64; bool, complex, str and object raise TypeError.
    """

    def __new__(
        cls,
        cards: Sequence[int],
        scopes: Sequence[Sequence[int]],
        tables: _Tables | None = None,
        memory_cap_bytes: int | None = None,
    ) -> CoordinationGraph:
        """The graph; its tables' memory is checked against `memory_cap_bytes` (default
        4 GiB) before they are allocated (`MemoryError` above it)."""
    @property
    def num_vars(self) -> int: ...
    @property
    def num_factors(self) -> int: ...
    @property
    def cards(self) -> list[int]: ...
    @property
    def scopes(self) -> list[list[int]]: ...
    def eval(self, assignment: npt.ArrayLike) -> float:
        """Σ_k f_k(x) for a full assignment."""
    def max_plus(
        self,
        max_iterations: int = 200,
        damping: float = 0.5,
        tolerance: float = 1e-9,
        memory_cap_bytes: int | None = None,
    ) -> tuple[float, _IntArray, int, bool]:
        """Max-plus message passing: (exact value of the best assignment found, the assignment,
        iterations, converged); a lower bound on the optimum, exact on converged trees."""
    @staticmethod
    def from_uai(text: str) -> CoordinationGraph:
        """A model in the UAI format (MARKOV or BAYES) as the graph of its log-potentials."""
    def to_uai(self) -> str:
        """The graph as a UAI MARKOV file (potentials exp(f))."""
    def compile(
        self,
        heuristic: str = "min-fill",
        order: Sequence[int] | None = None,
        max_entries: int | None = None,
        memory_cap_bytes: int | None = None,
    ) -> EliminationPlan:
        """Compiles the elimination plan once (heuristic "min-fill", "min-degree" or
        "weighted-min-fill", or an explicit order)."""

@final
class EliminationPlan:
    """A compiled plan with its workspaces. Single queries use the tables set by
    ``set_tables`` (or passed as ``tables=``); batched queries take tables with a leading batch
    axis B and do not touch them. Every query releases the GIL while it computes: do not modify
    an input array from another thread during a call, and use one plan per thread (a plan in use
    raises RuntimeError when called concurrently; ``copy.deepcopy(plan)`` gives another). Errors
    raise ValueError (MemoryError when a workspace would exceed the memory cap) with the Rust
    message. Picklable: the structure, the current tables, the order and the caps travel, and
    unpickling recompiles with that order (the same plan)."""

    @property
    def num_vars(self) -> int: ...
    @property
    def num_factors(self) -> int: ...
    @property
    def induced_width(self) -> int: ...
    @property
    def order(self) -> list[int]: ...
    @property
    def total_entries(self) -> int:
        """Length of a packed table array (all factors' entries)."""
    @property
    def factor_offsets(self) -> list[int]: ...
    @property
    def scopes(self) -> list[list[int]]: ...
    @property
    def cards(self) -> list[int]: ...
    def set_tables(self, tables: _Tables) -> None:
        """Refills the single-instance tables; on error the previous values are kept."""
    def tables(self) -> _FloatArray:
        """The current single-instance tables, packed, declared order."""
    def max(self, tables: _Tables | None = None) -> tuple[float, _IntArray]:
        """(max_x Σ_k f_k(x), a maximising assignment)."""
    def ln_partition(self, beta: float = 1.0, tables: _Tables | None = None) -> float:
        """ln Σ_x exp(β Σ_k f_k(x))."""
    def marginals(
        self, beta: float = 1.0, tables: _Tables | None = None
    ) -> tuple[float, list[_FloatArray], list[_FloatArray]]:
        """(ln Z, per-variable marginals, per-factor marginals shaped like the declared scope);
        ValueError for an infeasible model (every assignment -inf), as ``sample``."""
    def sample(
        self, beta: float = 1.0, seed: int = 0, num_samples: int = 1, tables: _Tables | None = None
    ) -> _IntArray:
        """Exact draws from p(x) ∝ exp(β Σ_k f_k(x)), shape (num_samples, num_vars)."""
    def max_batch(self, tables: _Tables) -> tuple[_FloatArray, _IntArray]:
        """(maxima (B,), assignments (B, num_vars)); tables shaped (B, *cards) / (B, entries)
        per factor, or packed (B, total_entries)."""
    def ln_partition_batch(self, tables: _Tables, beta: float = 1.0) -> _FloatArray:
        """ln Z per instance, (B,)."""
    def marginals_batch(
        self, tables: _Tables, beta: float = 1.0
    ) -> tuple[_FloatArray, list[_FloatArray], list[_FloatArray]]:
        """(ln Z (B,), per-variable marginals (B, cards[v]), per-factor marginals (B, *cards of
        the factor, declared scope order)); ValueError naming the first infeasible instance."""
    def sample_batch(self, tables: _Tables, beta: float = 1.0, seed: int = 0) -> _IntArray:
        """One draw per instance, (B, num_vars); instance b from stream (seed, b)."""

@final
class Simulator:
    """A Rust simulator (SysAdmin, FireFightingGraph or a factored MDP) with its random stream
    and state. Picklable (``copy.deepcopy``, ``pickle``, ``multiprocessing``): a copy carries the
    environment's parameters, the generator's state and the current state, and continues exactly
    as the original would. One call at a time (RuntimeError from another thread meanwhile)."""

    @staticmethod
    def sysadmin(
        topology: str = "star",
        n: int | None = None,
        rings: int | None = None,
        parents: Sequence[Sequence[int]] | None = None,
        params_json: str | None = None,
    ) -> Simulator: ...
    @staticmethod
    def firefighting(n: int = 5, params_json: str | None = None) -> Simulator: ...
    @staticmethod
    def factored_mdp(
        state_cards: Sequence[int],
        action_counts: Sequence[int],
        transitions: Sequence[tuple[int, Sequence[int], Sequence[int], npt.ArrayLike]],
        rewards: Sequence[tuple[int, Sequence[int], Sequence[int], npt.ArrayLike]],
        discount: float = 0.95,
        initial_state: Sequence[int] | None = None,
        uniform_initial: bool = False,
    ) -> Simulator:
        """A factored MDP given as tables (CPT rows over (state parents, agent parents))."""
    @property
    def kind(self) -> str: ...
    @property
    def num_agents(self) -> int: ...
    @property
    def action_counts(self) -> list[int]: ...
    @property
    def state_cards(self) -> list[int]: ...
    @property
    def local_state_vars(self) -> list[list[int]]: ...
    @property
    def discount(self) -> float: ...
    @property
    def params_json(self) -> str: ...
    @property
    def state(self) -> list[int]: ...
    def reset(self, seed: int | None = None) -> list[int]: ...
    def step(self, actions: Sequence[int]) -> tuple[list[int], list[float]]: ...
    def step_arrays(self, actions: npt.NDArray[np.int64]) -> tuple[_IntArray, _FloatArray]:
        """``step`` for arrays: an int64 action per agent in, the new state (int64) and the
        rewards (float64) out; an out-of-range action raises ValueError naming the agent."""

@final
class QFunction:
    """A linear factored Q-function; JSON files in the Rust crate's format. Picklable (through
    that JSON: structure and weights)."""

    @property
    def num_features(self) -> int: ...
    @property
    def weights(self) -> _FloatArray: ...
    def set_weights(self, weights: Sequence[float]) -> None: ...
    @property
    def layout(self) -> str | None:
        """"simulator", "adapter" (a Basis over a ParallelEnvAdapter's state), or None."""
    @property
    def state_cards(self) -> list[int]: ...
    @property
    def real_inputs(self) -> int: ...
    @property
    def induced_width(self) -> int: ...
    def greedy(self, state: _State) -> tuple[_IntArray, float]:
        """(argmax_a Q(state, a), its value)."""
    def softmax_sample(self, state: _State, beta: float, seed: int) -> _IntArray:
        """A joint action from π(a|x) ∝ exp(β Q(x, a)), reproducible from seed."""
    def value(self, state: _State, action: npt.ArrayLike) -> float: ...
    def ln_partition(self, state: _State, beta: float) -> float: ...
    def to_json(self) -> str: ...
    @staticmethod
    def from_json(json: str) -> QFunction: ...
    def save(self, path: str | PathLike[str]) -> None:
        """Writes the JSON file atomically."""
    @staticmethod
    def load(path: str | PathLike[str]) -> QFunction: ...

@final
class Basis:
    """Local features declared block by block over a flat state (discrete variables of
    ``state_cards`` and a real observation of ``real_inputs`` entries), for ``action_counts``
    agents; the basis of a Q-function on an environment that is not built in."""

    def __new__(
        cls, action_counts: Sequence[int], state_cards: Sequence[int] = ..., real_inputs: int = 0
    ) -> Basis: ...
    def add_constant(self, owner: int, name: str | None = None) -> None: ...
    def add_indicator(
        self, owner: int, state_vars: Sequence[int], agents: Sequence[int], name: str | None = None
    ) -> None:
        """Indicators of the joint values of ``state_vars`` and of ``agents``' actions."""
    def add_rbf(
        self,
        owner: int,
        inputs: Sequence[int],
        agents: Sequence[int],
        low: Sequence[float],
        high: Sequence[float],
        centres: int = 8,
        width: float = 0.5,
        normalized: bool = True,
        name: str | None = None,
    ) -> None:
        """Gaussian radial basis functions on a grid over the real entries ``inputs``, one copy
        per joint action of ``agents``."""
    def add_polynomial(
        self,
        owner: int,
        inputs: Sequence[int],
        agents: Sequence[int],
        degree: int,
        low: Sequence[float],
        high: Sequence[float],
        name: str | None = None,
    ) -> None:
        """Monomials of total degree <= ``degree`` of the scaled real entries ``inputs``."""
    @property
    def num_features(self) -> int: ...
    @property
    def num_blocks(self) -> int: ...
    @property
    def action_counts(self) -> list[int]: ...
    @property
    def state_cards(self) -> list[int]: ...
    @property
    def real_inputs(self) -> int: ...
    def q_function(self) -> QFunction:
        """A Q-function over this basis, every weight 0."""

def _restore_plan(
    cards: Sequence[int],
    scopes: Sequence[Sequence[int]],
    tables: npt.ArrayLike,
    order: Sequence[int],
    max_entries: int,
    memory_cap_bytes: int,
) -> EliminationPlan:
    """Unpickling of an :class:`EliminationPlan` (what its ``__reduce__`` returns)."""

def _restore_simulator(json: str) -> Simulator:
    """Unpickling of a :class:`Simulator`."""

def _restore_qfunction(json: str, layout: str | None = None) -> QFunction:
    """Unpickling of a :class:`QFunction`."""

def train(
    sim: Simulator, learner: str, basis: str = "pair", seed: int = 0, config_json: str | None = None
) -> tuple[QFunction, str]: ...
def evaluate(
    sim: Simulator, policy: QFunction | LocalPolicy, seed: int = 0, config_json: str | None = None
) -> str: ...
@final
class LocalPolicy:
    """The greedy joint policy of independent tabular agents (DR or DVF)."""

    @property
    def num_agents(self) -> int: ...
    def act(self, state: npt.ArrayLike) -> _IntArray:
        """Every agent's argmax on its own table at ``state``."""

def train_local(
    sim: Simulator, scheme: str, seed: int = 0, config_json: str | None = None
) -> tuple[LocalPolicy, str]:
    """DR ("dr") or DVF ("dvf") on a built-in environment; the policy and a JSON report."""
def exact(sim: Simulator, q: QFunction | None = None, config_json: str | None = None) -> str:
    """The exact optimum, random and (with q) greedy values of the model, as JSON."""
def train_foreign(
    adapter: object,
    learner: str,
    basis: Basis,
    discount: float,
    seed: int = 0,
    config_json: str | None = None,
) -> tuple[QFunction, str]:
    """A learner on a Python environment (``coordinated_rl.learn.ParallelEnvAdapter``)."""
def evaluate_foreign(
    adapter: object, q: QFunction, discount: float, seed: int = 0, config_json: str | None = None
) -> str:
    """The evaluation protocol on a Python environment, runs one after another."""
