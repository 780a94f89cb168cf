"""A thin, typed wrapper over the generated bandit.v1 stub: deadlines on every call, and retries
with exponential backoff for the calls that are safe to repeat.

Which calls are retried, and why (only on UNAVAILABLE or DEADLINE_EXCEEDED: the server was not
reached, or did not answer in time, so the first attempt may or may not have taken effect):

* ``get_model``, ``list_models``, ``get_regret``, ``get_arm``: reads, idempotent.
* ``reward``: the server keeps the first reward of an event id and answers a repeat with
  ``duplicate = True`` without changing anything (it deduplicates by event id), so repeating it
  is safe. A retry whose first attempt had in fact been applied therefore returns True.
* ``activate``: a repeat finds the decision active and answers ``already_active = True``.
* ``choose`` *only with a caller-given* ``event_id``: the server refuses a second decision with
  the same id (ALREADY_EXISTS), so a retry can never make two decisions. If the retry meets
  ALREADY_EXISTS, the first attempt did decide, but its answer was lost: ``AlreadyDecided`` is
  raised (the event id is valid; reward it as usual). Without an ``event_id`` the server
  generates one per call, a repeat would be a second decision, and ``choose`` is not retried.

Never retried: ``create_model``, ``update_model``, ``delete_model`` (a repeat may meet its own
first attempt, e.g. ALREADY_EXISTS or NOT_FOUND) and ``choose`` without an event id.

Errors: every failed call raises ``BanditError`` with the gRPC status code and the server's
message (which names the offending field for INVALID_ARGUMENT).

Threading: a BanditClient may be shared by threads (gRPC channels and stubs are thread-safe);
each method blocks its caller.
"""

from __future__ import annotations

import dataclasses
import random
import time
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Union

import grpc
from google.protobuf import duration_pb2

from bandit.v1 import bandit_pb2
from bandit.v1 import bandit_pb2_grpc

_RETRYABLE = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)

Context = Union[Sequence[float], Mapping[str, float]]

_POLICIES = {
    "linucb": bandit_pb2.LINUCB,
    "linear_ts": bandit_pb2.LINEAR_TS,
    "epsilon_greedy": bandit_pb2.EPSILON_GREEDY,
    "decaying_epsilon": bandit_pb2.DECAYING_EPSILON,
    "ucb1": bandit_pb2.UCB1,
    "beta_ts": bandit_pb2.BETA_TS,
    "softmax": bandit_pb2.SOFTMAX,
}


class BanditError(Exception):
    """A call failed: ``code`` is the grpc.StatusCode, ``message`` the server's explanation."""

    def __init__(self, code: grpc.StatusCode, message: str, method: str):
        super().__init__(f"{method}: {code.name}: {message}")
        self.code = code
        self.message = message
        self.method = method


class AlreadyDecided(BanditError):
    """A retried choose met its own first attempt: the decision ``event_id`` exists on the
    server (reward it as usual) but the chosen arm was not received."""

    def __init__(self, event_id: str, message: str):
        super().__init__(grpc.StatusCode.ALREADY_EXISTS, message, "Choose")
        self.event_id = event_id


@dataclasses.dataclass(frozen=True)
class Decision:
    event_id: str
    arm_id: str
    propensity: float  # probability with which the policy chose this arm
    model_version: int


@dataclasses.dataclass(frozen=True)
class Regret:
    model: str
    decisions: int
    rewards_received: int
    defaulted: int
    pending: int
    mean_reward: float
    cumulative_regret: float
    cumulative_regret_lo: float
    cumulative_regret_hi: float
    recent_regret_rate: float
    recent_regret_rate_lo: float
    recent_regret_rate_hi: float


def _features(values: Context) -> bandit_pb2.Features:
    f = bandit_pb2.Features()
    if isinstance(values, Mapping):
        for k, v in values.items():
            f.named[k] = float(v)
    else:
        f.dense.extend(float(v) for v in values)
    return f


class BanditClient:
    """Connects to ``target`` ("host:port").

    deadline_s: deadline of every attempt (each retry gets a fresh one).
    max_retries: retries after the first attempt of a retryable call.
    initial_backoff_s, max_backoff_s: the wait before retry n is
        min(max_backoff_s, initial_backoff_s * 2**n) times a random factor in [0.5, 1] (jitter
        keeps many clients from retrying in step).
    token: sent as "authorization: Bearer <token>" when the server requires one.
    """

    def __init__(
        self,
        target: str = "localhost:50051",
        *,
        deadline_s: float = 2.0,
        max_retries: int = 3,
        initial_backoff_s: float = 0.05,
        max_backoff_s: float = 1.0,
        token: Optional[str] = None,
        channel: Optional[grpc.Channel] = None,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if deadline_s <= 0:
            raise ValueError("deadline_s must be > 0")
        if max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        if not 0 < initial_backoff_s <= max_backoff_s:
            raise ValueError("need 0 < initial_backoff_s <= max_backoff_s")
        self._channel = channel if channel is not None else grpc.insecure_channel(target)
        self._stub = bandit_pb2_grpc.BanditServiceStub(self._channel)
        self._deadline_s = deadline_s
        self._max_retries = max_retries
        self._initial_backoff_s = initial_backoff_s
        self._max_backoff_s = max_backoff_s
        self._metadata = (("authorization", f"Bearer {token}"),) if token else None
        self._sleep = sleep
        self._random = random.Random()

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "BanditClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def wait_ready(self, timeout_s: float = 10.0) -> None:
        """Blocks until the channel is connected (raises grpc.FutureTimeoutError otherwise)."""
        grpc.channel_ready_future(self._channel).result(timeout=timeout_s)

    # ------------------------------------------------------------------ plumbing

    def _call(self, name: str, request, *, retryable: bool, on_retry_error=None):
        method = getattr(self._stub, name)
        attempt = 0
        while True:
            try:
                return method(request, timeout=self._deadline_s, metadata=self._metadata)
            except grpc.RpcError as e:
                code = e.code()
                if attempt > 0 and on_retry_error is not None:
                    on_retry_error(code, e.details() or "")
                if not retryable or code not in _RETRYABLE or attempt >= self._max_retries:
                    raise BanditError(code, e.details() or "", name) from None
                backoff = min(self._max_backoff_s, self._initial_backoff_s * (2**attempt))
                self._sleep(backoff * self._random.uniform(0.5, 1.0))
                attempt += 1

    # ------------------------------------------------------------------ models (not retried)

    def create_model(
        self,
        name: str,
        *,
        context_dim: int,
        policy: str = "linucb",
        reward_window_s: float = 3600.0,
        seed: int = 0,
        **spec_fields,
    ) -> bandit_pb2.Model:
        """Creates a model. ``spec_fields`` are further bandit.v1.ModelSpec fields (alpha=1.0,
        default_reward=0.0, ...). Not retried (a repeat would meet ALREADY_EXISTS)."""
        if policy not in _POLICIES:
            raise ValueError(f"policy must be one of {sorted(_POLICIES)}, got {policy!r}")
        spec = bandit_pb2.ModelSpec(
            name=name, policy=_POLICIES[policy], context_dim=context_dim, seed=seed, **spec_fields
        )
        spec.reward_window.CopyFrom(_duration(reward_window_s))
        return self._call(
            "CreateModel", bandit_pb2.CreateModelRequest(spec=spec), retryable=False
        )

    def update_model(self, spec: bandit_pb2.ModelSpec) -> bandit_pb2.Model:
        """Replaces the mutable fields of a model. Not retried."""
        return self._call(
            "UpdateModel", bandit_pb2.UpdateModelRequest(spec=spec), retryable=False
        )

    def delete_model(self, name: str) -> None:
        """Deletes a model and its data. Not retried (a repeat would meet NOT_FOUND)."""
        self._call("DeleteModel", bandit_pb2.DeleteModelRequest(name=name), retryable=False)

    # ------------------------------------------------------------------ reads (retried)

    def get_model(self, name: str) -> bandit_pb2.Model:
        return self._call("GetModel", bandit_pb2.GetModelRequest(name=name), retryable=True)

    def list_models(self) -> List[bandit_pb2.Model]:
        return list(
            self._call("ListModels", bandit_pb2.ListModelsRequest(), retryable=True).models
        )

    def get_regret(self, model: str) -> Regret:
        r = self._call("GetRegret", bandit_pb2.GetRegretRequest(model=model), retryable=True)
        return Regret(
            model=r.model,
            decisions=r.decisions,
            rewards_received=r.rewards_received,
            defaulted=r.defaulted,
            pending=r.pending,
            mean_reward=r.mean_reward,
            cumulative_regret=r.cumulative_regret,
            cumulative_regret_lo=r.cumulative_regret_lo,
            cumulative_regret_hi=r.cumulative_regret_hi,
            recent_regret_rate=r.recent_regret_rate,
            recent_regret_rate_lo=r.recent_regret_rate_lo,
            recent_regret_rate_hi=r.recent_regret_rate_hi,
        )

    def get_arm(
        self, model: str, arm_id: str, context: Optional[Context] = None
    ) -> bandit_pb2.GetArmResponse:
        req = bandit_pb2.GetArmRequest(model=model, arm_id=arm_id)
        if context is not None:
            req.context.CopyFrom(_features(context))
        return self._call("GetArm", req, retryable=True)

    # ------------------------------------------------------------------ serving

    def choose(
        self,
        model: str,
        context: Context,
        arms: Sequence[str],
        *,
        event_id: Optional[str] = None,
        arm_features: Optional[Dict[str, Context]] = None,
        defer_learning: bool = False,
    ) -> Decision:
        """Picks one of ``arms`` for ``context`` (dense list, or {name: value} hashed by the
        server). Retried only when ``event_id`` is given (see the module docstring); raises
        AlreadyDecided when a retry finds the decision already made."""
        req = bandit_pb2.ChooseRequest(model=model, defer_learning=defer_learning)
        req.context.CopyFrom(_features(context))
        for arm in arms:
            c = req.candidates.add(arm_id=arm)
            if arm_features and arm in arm_features:
                c.features.CopyFrom(_features(arm_features[arm]))
        if event_id is not None:
            req.event_id = event_id

        def on_retry_error(code, message):
            if code == grpc.StatusCode.ALREADY_EXISTS:
                raise AlreadyDecided(event_id, message)

        r = self._call(
            "Choose",
            req,
            retryable=event_id is not None,
            on_retry_error=on_retry_error if event_id is not None else None,
        )
        return Decision(
            event_id=r.event_id,
            arm_id=r.arm_id,
            propensity=r.propensity,
            model_version=r.model_version,
        )

    def reward(self, event_id: str, reward: float, *, model: Optional[str] = None) -> bool:
        """Reports the reward of a decision. Returns True when the server already had a reward
        for it (a duplicate: nothing changed). Retried: the server deduplicates by event id."""
        req = bandit_pb2.RewardRequest(event_id=event_id, reward=reward, model=model or "")
        return self._call("Reward", req, retryable=True).duplicate

    def activate(self, event_id: str, *, model: Optional[str] = None) -> bool:
        """Marks a defer_learning decision as shown. Returns True when it already was active.
        Retried (a repeat answers already_active)."""
        req = bandit_pb2.ActivateRequest(event_id=event_id, model=model or "")
        return self._call("Activate", req, retryable=True).already_active

    def drain(self, max_wait_s: float = 1.0) -> bool:
        """Waits (server-side, at most max_wait_s, capped at 1 s) until the learner has applied
        every event logged before the call; returns whether it has. Retried (it only waits)."""
        req = bandit_pb2.DrainRequest()
        req.max_wait.CopyFrom(_duration(max_wait_s))
        return self._call("Drain", req, retryable=True).caught_up


def _duration(seconds: float) -> duration_pb2.Duration:
    d = duration_pb2.Duration()
    d.FromNanoseconds(int(round(seconds * 1e9)))
    return d
