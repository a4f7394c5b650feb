"""What happens over time: the paper's execution options (appendix C), around a pure policy.

`GPIRuntime` wraps a fitted `GPIPolicy` for `n_envs` environments stepped
together and adds, each optional and off by default:

* query noise: Gaussian noise on the actuated coordinates of the query, σ
  annealed geometrically from `noise_start` to `noise_end` over
  `noise_steps` policy steps, then held (the paper: 0.1 → 0.001 in
  normalised units; `noise_scale` converts to state units, e.g. 512 px);
* subsampling: each query sees a random subset of the demos, a fraction
  (`subsample`) or a number (`subsample_count`) of them (a mask; the policy is
  not rebuilt);
* smoothing: u ← α·u + (1 − α)·u_prev (α = 1: off);
* suppression: the (demo, index) pairs used in the last M queries are
  excluded from the search, so their next-nearest states take their place;
* action horizon H: after a query, H − 1 more steps follow the same demos'
  flows with κ advanced one sample per step (weights kept, attraction
  evaluated at the current observation), then the next query;
* commitment (`commit_margin`, in distance units): the demo that weighed most at
  the last query keeps its place unless another is nearer by more than the margin:
  its distance counts `commit_margin` less in the search and the weights (a
  hysteresis, so near-ties do not flip the dominant demo every step);
* stall escape (`stall_steps` N > 0): when the actuated coordinates moved less than
  `stall_ratio` of the motion the actions asked for over the last N steps, the
  followed demo's states within `stall_window` samples of κ are left out of the
  search for `stall_exclude_steps` steps (suppression, triggered by the stall) and
  the next step queries, so the policy takes another demo.

Per episode the runtime counts how often the dominant demo changed between
queries (`dominant_switches`) and, with stall escape on, the stalls it broke
(`stalls`): `episode_counts`, which the controllers add to each episode's record.

Beside ours, the variants the paper's authors' released code runs, each one
option (the studies compare them):

* `horizon_mode="authors"`: each query takes the single nearest demo *state*
  and follows the next H states of its demo (progression and attraction at
  each step); every state so followed is left out of the search for the rest
  of the episode;
* `noise_on="state"`: the noise on every observed state coordinate, not only
  the actuated ones (`noise_scale` then one unit per state coordinate);
* `subsample_mode="states-per-episode"`: a random fraction of the demo
  *states*, drawn once when the episode starts, instead of a fresh subset of
  demos at each query ("demos-per-query").

The same seed gives the same actions. Env b's random stream depends only on
its own seed, so results do not change with the number of environments.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from gpi.flows import compose
from gpi.policy import GPIPolicy, Query
from gpi.search import Restriction

__all__ = ["GPIRuntime", "RuntimeOptions", "StepRecord"]


@dataclass(frozen=True)
class RuntimeOptions:
    """Execution options; the defaults do nothing beyond `policy.act`."""

    horizon: int = 1
    smoothing: float = 1.0
    noise_start: float = 0.0
    noise_end: float = 0.0
    noise_steps: int = 100
    noise_scale: float = 1.0
    subsample: float | None = None  # fraction of the demos visible per query, in (0, 1]
    subsample_count: int | None = None  # or a number of demos (>= 1); not both
    suppress_steps: int = 0
    horizon_mode: str = "ours"  # or "authors" (see the module doc)
    noise_on: str = "actuated"  # or "state": every observed state coordinate
    subsample_mode: str = "demos-per-query"  # or "states-per-episode"
    commit_margin: float = 0.0  # distance units: the last dominant demo's advantage
    stall_steps: int = 0  # N: steps over which a stall is measured (0: off)
    stall_ratio: float = 0.1  # moved < ratio · asked over N steps: a stall
    stall_exclude_steps: int = 20  # M: steps the stalled stretch stays excluded
    stall_window: int = 10  # samples each side of κ excluded
    plan_rate: float = 1.0  # demo samples κ advances per step along a plan (H > 1)

    def __post_init__(self):
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon: expected an integer >= 1, got {self.horizon!r}")
        if not 0.0 < self.smoothing <= 1.0:
            raise ValueError(f"smoothing: expected 0 < alpha <= 1, got {self.smoothing!r}")
        for name in ("noise_start", "noise_end"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a finite sigma >= 0, got {v!r}")
        if self.noise_start > 0 and self.noise_end <= 0:
            raise ValueError("noise_end: must be > 0 when noise_start > 0 (geometric annealing)")
        if not isinstance(self.noise_steps, int) or self.noise_steps < 1:
            raise ValueError(f"noise_steps: expected an integer >= 1, got {self.noise_steps!r}")
        if not (np.all(np.isfinite(self.noise_scale)) and np.all(np.asarray(self.noise_scale) > 0)):
            raise ValueError(f"noise_scale: expected > 0, got {self.noise_scale!r}")
        s = self.subsample
        # two options, so that 1 (one demo) and 1.0 (all of them) cannot be confused
        if s is not None:
            if isinstance(s, (bool, int, np.integer)):
                raise ValueError(
                    f"subsample: a fraction in (0, 1] (a float), got the integer {s!r}; "
                    "for a number of demos use subsample_count"
                )
            if not isinstance(s, (float, np.floating)) or not 0.0 < s <= 1.0:
                raise ValueError(f"subsample: expected a fraction in (0, 1], got {s!r}")
        c = self.subsample_count
        if c is not None:
            if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 1:
                raise ValueError(f"subsample_count: expected an integer >= 1, got {c!r}")
            if s is not None:
                raise ValueError("subsample, subsample_count: give one of them, not both")
        for name, allowed in _MODES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: expected one of {allowed}, got {getattr(self, name)!r}")
        if self.subsample_mode == "states-per-episode" and self.subsample_count is not None:
            raise ValueError(
                "subsample_count: a number of demos, for subsample_mode 'demos-per-query'; "
                "'states-per-episode' takes a fraction (subsample)"
            )
        if self.subsample_mode != "demos-per-query" and c is None and (s is None or s >= 1.0):
            raise ValueError(
                f"subsample_mode: {self.subsample_mode!r} draws a fraction of each demo's "
                "states; without subsample < 1 there is nothing to draw (it would be ignored)"
            )
        if not isinstance(self.suppress_steps, int) or self.suppress_steps < 0:
            raise ValueError(
                f"suppress_steps: expected an integer >= 0, got {self.suppress_steps!r}"
            )
        m = self.commit_margin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not np.isfinite(m) or m < 0:
            raise ValueError(f"commit_margin: expected a finite number >= 0, got {m!r}")
        for name in ("stall_steps", "stall_exclude_steps", "stall_window"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name}: expected an integer >= 0, got {v!r}")
        r = self.stall_ratio
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0.0 < r <= 1.0:
            raise ValueError(f"stall_ratio: expected a fraction in (0, 1], got {r!r}")
        p = self.plan_rate
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not np.isfinite(p) or p <= 0:
            raise ValueError(f"plan_rate: expected a finite number > 0, got {p!r}")
        if p != 1.0 and self.horizon_mode == "authors":
            raise ValueError("plan_rate: with horizon_mode 'ours' (the authors' follows states)")
        if self.stall_steps > 0 and self.horizon_mode == "authors":
            raise ValueError("stall_steps: stall escape with horizon_mode 'ours' only")

    def sigma(self, step: int) -> float:
        """Noise σ (before `noise_scale`) at policy step `step` (0-based)."""
        if self.noise_start == 0:
            return 0.0
        frac = min(step, self.noise_steps) / self.noise_steps
        return float(self.noise_start * (self.noise_end / self.noise_start) ** frac)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["noise_scale"] = np.asarray(self.noise_scale, float).tolist()
        return d


@dataclass(frozen=True)
class StepRecord:
    """What one runtime step computed, one row per stepped env (`GPIRuntime.record`).

    queried (B,) bool: the row searched (else it followed its plan); query (B, n)
    the state the search ran from (the observation plus noise; the observation on
    a followed step); excluded: per row, the flat demo-state indices left out of
    its search (suppression, the authors' horizon; empty when none); demo (B, K)
    (−1: slot not composed), index (B, K) κ within each demo (advanced along the
    plan on a followed step), distance (B, K) d(x | Γ) at the observation on a
    followed step, weight (B, K), progression and attraction (B, K, m) with λ
    applied, action (B, m) the runtime's output (after smoothing), in the
    policy's action frame.
    """

    t: np.ndarray
    queried: np.ndarray
    query: np.ndarray
    excluded: tuple
    demo: np.ndarray
    index: np.ndarray
    distance: np.ndarray
    weight: np.ndarray
    progression: np.ndarray
    attraction: np.ndarray
    action: np.ndarray

    def row(self, r: int) -> dict:
        """Row r as a dict of arrays (the record of one env)."""
        return {name: getattr(self, name)[r] for name in self.__dataclass_fields__}


_MODES = {
    "horizon_mode": ("ours", "authors"),
    "noise_on": ("actuated", "state"),
    "subsample_mode": ("demos-per-query", "states-per-episode"),
}


class GPIRuntime:
    """A stateful controller for `n_envs` environments around a pure `GPIPolicy`.

    Usage::

        rt = GPIRuntime(policy, RuntimeOptions(horizon=8), n_envs=4)
        rt.reset(seed=0)
        actions = rt.step(observations)   # (4, n) -> (4, m)
    """

    def __init__(
        self,
        policy: GPIPolicy,
        options: RuntimeOptions | None = None,
        n_envs: int = 1,
        action_frame=None,
        keep_query: bool = True,
        any_batch: bool = False,
        record: bool = False,
    ):
        """`action_frame`: where actions of different steps can be mixed, for smoothing.
        None: the features' own frame. Else an object with `to_common(X, u)` and
        `from_common(X, u)` (X the features of this step), e.g. a task adapter whose
        features live in a frame that moves (PushT's block frame): smoothing then
        mixes world displacements, not block-frame ones of different blocks.
        `keep_query`: keep every search's full answer in `last_query` (explanations,
        overlays, compositions that read it); False lets options that need no query
        (no noise, subsampling, suppression or horizon) take the policy's act-only
        path (`GPIPolicy.act_batch`: the same actions, faster) with `last_query` None.
        `any_batch`: with options that keep nothing per env (no horizon, noise,
        subsampling, suppression or smoothing), `step` takes any number of rows (a
        task controller used on a batch of states); else one row per env.
        `record`: keep what each step computed in `last_record` (a `StepRecord`:
        the query it ran, the excluded states, the K demos, κ, distances,
        weights, both flows and the action); may be switched on later."""
        policy.check_fitted()
        if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
            raise ValueError(f"n_envs: expected an integer >= 1, got {n_envs!r}")
        self.policy = policy
        self.options = options if options is not None else RuntimeOptions()
        self.n_envs = n_envs
        self.action_frame = action_frame
        self.last_query: Query | None = None  # the last search, for explanations
        self.last_input: np.ndarray | None = None  # the (noisy) states it searched from
        self.last_envs = np.zeros(0, dtype=np.int64)  # the env of each of its rows
        # κ of the last step, query or follow, one row per stepped row: the flat index on
        # each composed demo and its weight (0 where fewer than k demos were composed);
        # None on the act-only path. What an adapter composing its own flows reads
        self.step_flat: np.ndarray | None = None
        self.step_weight: np.ndarray | None = None
        self.queried = np.zeros(n_envs, dtype=bool)  # which envs searched in the last step
        self.record = record
        self.last_record: StepRecord | None = None
        self._rec: dict | None = None  # the record being filled during a step
        self._all_envs = np.arange(n_envs)
        self._all_envs_query = np.ones(n_envs, dtype=bool)
        self._phase_forced = np.zeros(n_envs, dtype=bool)  # a stall: query next step
        o = self.options
        # every env searches every step under suppression at most: `_query`'s short way
        # (no noise, subsets, stalls, commitment or record to assemble)
        self._lean = (
            o.horizon == 1
            and o.horizon_mode == "ours"
            and o.noise_start == 0
            and o.subsample is None
            and o.subsample_count is None
            and o.commit_margin == 0
            and o.stall_steps == 0
        )
        plain = self._lean and o.suppress_steps == 0
        self._authors_horizon = o.horizon_mode == "authors"
        self._episode_states = o.subsample is not None and o.subsample_mode == "states-per-episode"
        self._act_only = not keep_query and plain
        d = policy.demos_
        # the query noise's scale per coordinate it goes on, and those coordinates
        self._noise_scale = None
        if o.noise_start > 0:
            self._noise_scale = np.broadcast_to(
                np.asarray(o.noise_scale, float),
                (d.state_dim,) if o.noise_on == "state" else d.actuated.shape,
            )
        self._noised = d.actuated[d.observed]
        # options that keep nothing per env: any number of rows may be stepped at once
        self._any_batch = any_batch and plain and o.smoothing == 1.0
        self.reset()

    def reset(self, seed=None, env_ids=None) -> None:
        """Start new episodes for all envs, or for `env_ids`.

        `seed`: None (fresh entropy), an int (env b gets the b-th spawn of
        SeedSequence(seed)), or one int per reset env (env b gets
        `default_rng(seed[b])`, the same stream a single-env runtime with
        that seed would use).
        """
        ids = list(range(self.n_envs)) if env_ids is None else [int(i) for i in env_ids]
        if any(not 0 <= i < self.n_envs for i in ids):
            raise ValueError(f"env_ids: expected indices in [0, {self.n_envs}), got {ids}")
        if len(set(ids)) != len(ids):  # two seeds for one env: the first would be lost
            raise ValueError(f"env_ids: each env once, got {ids}")
        if seed is None or np.isscalar(seed):
            seqs = np.random.SeedSequence(seed).spawn(len(ids))
            rngs = [np.random.default_rng(s) for s in seqs]
        else:
            seeds = list(seed)
            if len(seeds) != len(ids):
                raise ValueError(f"seed: {len(seeds)} seeds for {len(ids)} environments")
            rngs = [np.random.default_rng(int(s)) for s in seeds]
        if not hasattr(self, "_rng"):
            n, m, K = self.n_envs, self.policy.demos_.action_dim, self.policy.k_
            self._rng = [None] * n
            self._t = np.zeros(n, dtype=np.int64)
            self._prev = np.zeros((n, m))
            self._has_prev = np.zeros(n, dtype=bool)
            # suppression's memory: per env the flat states of its last M queries (−1:
            # an empty slot), a ring, and how many queries it has taken; it grows with
            # the queries taken, up to M
            self._memory = np.full((n, min(max(1, self.options.suppress_steps), 8), K), -1,
                                   np.int64)  # fmt: skip
            self._remembered = np.zeros(n, dtype=np.int64)
            # each env's plan (the demos its last query composed, an action horizon
            # follows): κ's flat index, weight and demo per slot; demo −1 and weight 0
            # in the slots past what it composed
            self._plan_flat = np.zeros((n, K))
            self._plan_weight = np.zeros((n, K))
            self._plan_demo = np.full((n, K), -1, dtype=np.int64)
            self._followed: list[list[int]] = [[] for _ in range(n)]  # authors' horizon
            self._state_mask = [None] * n  # states-per-episode subsampling
            self._phase = np.zeros(n, dtype=np.int64)  # steps since the last query
            self._dominant = np.full(n, -1, dtype=np.int64)  # the last query's top demo
            self._switches = np.zeros(n, dtype=np.int64)
            self._stalls = np.zeros(n, dtype=np.int64)
            self._moved: list[deque] = [deque() for _ in range(n)]  # actuated features
            self._asked: list[deque] = [deque() for _ in range(n)]  # |u| per step
            self._stall_ex = [np.zeros(0, np.int64) for _ in range(n)]
            self._stall_until = np.zeros(n, dtype=np.int64)
        d = self.policy.demos_
        for i, r in zip(ids, rngs):
            self._rng[i] = r
            self._t[i] = 0
            self._has_prev[i] = False
            self._memory[i] = -1
            self._remembered[i] = 0
            self._followed[i] = []
            self._phase[i] = 0
            self._dominant[i] = -1
            self._switches[i] = self._stalls[i] = 0
            self._moved[i] = deque(maxlen=self.options.stall_steps + 1)
            self._asked[i] = deque(maxlen=max(1, self.options.stall_steps))
            self._stall_ex[i] = np.zeros(0, np.int64)
            self._stall_until[i] = 0
            if self._episode_states:  # drawn once, at the start of the episode
                count = int(min(d.n_states, max(1, round(self.options.subsample * d.n_states))))
                mask = np.zeros(d.n_states, dtype=bool)
                mask[r.choice(d.n_states, size=count, replace=False)] = True
                self._state_mask[i] = mask

    def step(self, obs) -> np.ndarray:
        """Actions for the current observations (n_envs, n) (or (n,) with one env)."""
        single = np.ndim(obs) == 1
        X = self.policy.validate_queries(np.atleast_2d(obs), "obs")
        B = X.shape[0]
        if B != self.n_envs and not self._any_batch:
            raise ValueError(
                f"obs: {B} observations for {self.n_envs} environments (one row per env: "
                "the runtime's options remember each env's past)"
            )
        opt = self.options
        envs, everyone = self._all_envs, self._all_envs_query
        self._stateful = B == self.n_envs
        if B != self.n_envs:  # stateless: a batch of any size
            envs, everyone = np.arange(B), np.ones(B, dtype=bool)
        K = self.policy.k_
        if self.record:
            m = self.policy.demos_.action_dim
            self._rec = {"t": self._t[envs].copy() if B == self.n_envs else np.zeros(B, int),
                         "query": X.copy(), "excluded": [np.zeros(0, np.int64)] * B,
                         "demo": np.full((B, K), -1), "index": np.full((B, K), np.nan),
                         "distance": np.full((B, K), np.nan), "weight": np.zeros((B, K)),
                         "progression": np.zeros((B, K, m)),
                         "attraction": np.zeros((B, K, m))}  # fmt: skip
        if self._act_only and not self.record:  # nothing reads the query: act-only
            self.queried = everyone
            self.last_input, self.last_envs = X, envs
            self.step_flat = self.step_weight = None
            u = self.policy.act_batch(X)
        elif opt.horizon == 1 and not self._authors_horizon:  # every env searches every step
            self.queried = everyone
            self.step_flat, self.step_weight = np.zeros((B, K)), np.zeros((B, K))
            u = self._query(X, envs, envs if B == self.n_envs else np.arange(B)).copy()
        else:
            self.queried = self._phase == 0
            query_envs = np.flatnonzero(self.queried)
            follow_envs = np.flatnonzero(~self.queried)
            u = np.zeros((self.n_envs, self.policy.demos_.action_dim))
            self.step_flat, self.step_weight = np.zeros((B, K)), np.zeros((B, K))
            if query_envs.size:
                u[query_envs] = self._query(X, query_envs, query_envs)
            if follow_envs.size:
                u[follow_envs] = self._follow(X, follow_envs)
        a = opt.smoothing
        if a < 1.0:
            frame = self.action_frame
            c = u if frame is None else frame.to_common(X, u)
            c = np.where(self._has_prev[:, None], a * c + (1.0 - a) * self._prev, c)
            self._prev = c.copy()
            self._has_prev[:] = True
            u = c if frame is None else frame.from_common(X, c)
        if B == self.n_envs:
            if opt.stall_steps > 0 and self.step_flat is not None:
                self._watch_stalls(X, u)
            self._t += 1
            if opt.horizon > 1 or opt.stall_steps > 0:  # (else every step queries)
                self._phase = np.where(self._phase_forced, 0, (self._phase + 1) % opt.horizon)
                self._phase_forced[:] = False
        if self._rec is not None:
            rec, self._rec = self._rec, None
            self.last_record = StepRecord(
                queried=self.queried.copy(),
                action=u.copy(),
                excluded=tuple(rec.pop("excluded")),
                **rec,
            )
        return u[0] if single else u

    def _note(self, rows, excluded=None, **columns) -> None:
        """Fill `rows` of the step's record (a no-op unless recording); K columns may
        be fewer than k (restricted searches, the authors' single nearest state)."""
        rec = self._rec
        if rec is None:
            return
        rows = np.atleast_1d(rows)
        for name, v in columns.items():
            v = np.asarray(v)
            if rec[name].ndim >= 2 and name != "query":
                rec[name][rows, : v.shape[1]] = v
            else:
                rec[name][rows] = v
        if excluded is not None:
            for row, ex in zip(rows, excluded):
                rec["excluded"][row] = ex[ex >= 0].copy()

    # -- internals ---------------------------------------------------------------------
    def _query(self, X, envs, rows) -> np.ndarray:
        """The search for envs `envs` (their rows `rows` of this step)."""
        opt, pol = self.options, self.policy
        d = pol.demos_
        if self._lean and envs is self._all_envs and self._rec is None:
            # every env at once, suppression at most: the remembered states as they are
            exclude = self._held(envs)
            if exclude is None or d.n_states > exclude.shape[1]:  # (else: below)
                Xq = X.copy()  # kept as `last_input`: not the caller's array
                r = None if exclude is None else Restriction(None, None, exclude)
                q = pol._query_within(pol._unit_queries(Xq, "obs"), r)
                return self._answer(q, X, Xq, envs, rows, exclude)
        Xq = X[envs]  # a copy (fancy indexing): the noise goes on it
        for row, b in enumerate(envs if opt.noise_start > 0 else ()):
            sigma = opt.sigma(int(self._t[b] // opt.horizon))
            if sigma > 0 and opt.noise_on == "state":  # every state coordinate
                Xq[row] += self._rng[b].normal(0.0, 1.0, d.state_dim) * sigma * self._noise_scale
            elif sigma > 0:
                noise = self._rng[b].normal(0.0, 1.0, d.actuated.size) * sigma * self._noise_scale
                Xq[row, self._noised] += noise[d.observed]
        # subsampling keeps a random subset of demos, suppression leaves out the
        # states used in the last M queries: both as compact lists the search
        # takes as they are (no (B, N) mask per query)
        demo_mask = exclude = state_mask = None
        if self._episode_states:
            state_mask = np.stack([self._state_mask[b] for b in envs])
        elif opt.subsample is not None or opt.subsample_count is not None:
            E = d.n_episodes
            count = opt.subsample_count if opt.subsample is None else opt.subsample * E
            count = int(min(E, max(1, round(count))))
            demo_mask = np.zeros((envs.size, E), dtype=bool)
            for row, b in enumerate(envs):
                demo_mask[row, self._rng[b].choice(E, size=count, replace=False)] = True
        # the authors' horizon: the states followed so far this episode; a broken
        # stall's stretch of the demo it followed, while it is left out (a stateless
        # batch of any size keeps neither)
        stalled = [()] * len(envs)
        if opt.stall_steps > 0 and self._stateful:
            stalled = [self._stall_ex[b] if self._t[b] < self._stall_until[b] else ()
                       for b in envs]  # fmt: skip
        others = 0
        if self._authors_horizon or opt.stall_steps > 0:
            others = max(len(self._followed[b]) + len(stalled[row]) for row, b in enumerate(envs))
        held = self._held(envs)
        remembered = 0 if held is None else held.shape[1]
        if remembered or others:
            width = max(1, remembered + others)
            if others:
                exclude = np.full((envs.size, width), -1, dtype=np.int64)
                if remembered:
                    exclude[:, :remembered] = held
            else:
                exclude = held
            for row, b in enumerate(envs if others else ()):
                at = remembered
                for used in (self._followed[b], stalled[row]):
                    exclude[row, at : at + len(used)] = used
                    at += len(used)
            if state_mask is not None:
                tight = np.flatnonzero(state_mask.sum(axis=1) <= width)
            elif demo_mask is None:
                tight = [] if d.n_states > width else range(envs.size)
            else:
                tight = np.flatnonzero(demo_mask @ d.lengths <= width)
            for row in tight:
                # a tiny demo set may be excluded whole: then every state is allowed
                dm = None if demo_mask is None else demo_mask[row : row + 1]
                sm = None if state_mask is None else state_mask[row : row + 1]
                allowed = Restriction(sm, dm, exclude[row : row + 1]).dense(d)
                if not allowed.any():
                    exclude[row] = -1
                    if demo_mask is not None:
                        demo_mask[row] = True
                    if state_mask is not None:
                        state_mask[row] = True
        # X was checked by `step`, and the restriction is built here, valid by construction:
        # neither is checked again (`query` would do both)
        restricted = state_mask is not None or demo_mask is not None or exclude is not None
        r = Restriction(state_mask, demo_mask, exclude) if restricted else None
        q = pol._query_within(pol._unit_queries(Xq, "obs"), r)
        if opt.commit_margin > 0:
            q = self._commit(q, Xq, envs, state_mask, demo_mask, exclude)
        return self._answer(q, X, Xq, envs, rows, exclude)

    def _answer(self, q: Query, X, Xq, envs, rows, exclude) -> np.ndarray:
        """A search's answer taken in: the dominant demo, κ and weights of the step,
        suppression's memory, the plan; the action."""
        opt, d = self.options, self.policy.demos_
        self._count_switches(q, envs)
        self.last_query, self.last_input, self.last_envs = q, Xq, envs
        if self._rec is not None:
            self._note(rows, excluded=exclude, query=Xq)
        if self._authors_horizon:
            return self._follow_nearest_state(X, q, envs, rows)
        full = q.demo.size == 0 or q.demo.min() >= 0  # every row composed k demos
        flats = q.index + d.starts[q.demo if full else np.maximum(q.demo, 0)]
        cols = q.demo.shape[1]  # fewer than k where fewer demos are visible
        if full and rows is self._all_envs and cols == self.step_flat.shape[1]:
            self.step_flat, self.step_weight = flats, q.weight  # every row, every slot
        else:
            self.step_flat[rows, :cols] = flats if full else np.where(q.demo >= 0, flats, 0.0)
            self.step_weight[rows, :cols] = (q.weight if full
                                             else np.where(q.demo >= 0, q.weight, 0.0))  # fmt: skip
        if self._rec is not None:
            self._note(rows, demo=q.demo, index=q.index, distance=q.distance, weight=q.weight,
                       progression=q.progression, attraction=q.attraction)  # fmt: skip
        if opt.suppress_steps > 0:  # remembered: each composed demo's nearest state
            nearest = np.rint(flats).astype(np.int64) if full else np.where(
                q.demo >= 0, np.rint(flats), -1).astype(np.int64)  # fmt: skip
            self._remember(envs, nearest)
        if opt.horizon == 1:
            return q.action  # no plan to follow
        # a row may compose fewer than k demos (restrictions): its other slots are empty
        self._plan(envs, q.demo, flats if full else np.where(q.demo >= 0, flats, 0.0),
                   q.weight if full else np.where(q.demo >= 0, q.weight, 0.0))  # fmt: skip
        return q.action

    def _at(self, envs):
        """Where envs `envs` sit in the per-env arrays: every env as a slice (views, no
        gathers), else their indices."""
        return slice(None) if envs is self._all_envs else envs

    def _held(self, envs) -> np.ndarray | None:
        """Suppression's memory of envs `envs`: the flat states of their filled queries
        (B, held·K), as wide as the most any of them remembers (−1: none), a copy; None
        where it holds nothing."""
        if self.options.suppress_steps == 0:
            return None
        at = self._at(envs)
        held = min(int(self._remembered[at].max()), self._memory.shape[1])
        return self._memory[at, :held].reshape(len(envs), -1).copy() if held else None

    def _plan(self, envs, demo, flat, weight) -> None:
        """The plans of envs `envs`: (B, ≤ K) demos (−1: an empty slot), κ and weights."""
        cols = demo.shape[1]
        self._plan_demo[envs] = -1
        self._plan_flat[envs] = 0.0
        self._plan_weight[envs] = 0.0
        self._plan_demo[envs, :cols] = demo
        self._plan_flat[envs, :cols] = flat
        self._plan_weight[envs, :cols] = weight

    def _remember(self, envs, nearest) -> None:
        """Suppression's memory: `nearest` (B, ≤ K) flat states (−1: none) as each env's
        newest query, in its ring of the last M (the oldest overwritten); the ring
        grows with the queries taken, up to M."""
        taken = self._remembered[self._at(envs)]
        cap = self._memory.shape[1]
        if cap < self.options.suppress_steps and taken.max() >= cap:  # twice as many
            n, _, K = self._memory.shape
            grown = np.full((n, min(self.options.suppress_steps, 2 * cap), K), -1, np.int64)
            grown[:, :cap] = self._memory  # not wrapped yet: it grows before it fills
            self._memory, cap = grown, grown.shape[1]
        at = taken % cap
        if nearest.shape[1] < self._memory.shape[2]:
            self._memory[envs, at] = -1
        self._memory[envs, at, : nearest.shape[1]] = nearest
        self._remembered[self._at(envs)] = taken + 1

    def _commit(self, q: Query, Xq, envs, state_mask, demo_mask, exclude) -> Query:
        """Commitment: per row, the last query's dominant demo p counts `commit_margin`
        (distance units) nearer than it is: in the weights where p is among the K,
        and, where it is not, in place of the farthest of them when p's distance less
        the margin beats it (p's own restricted search, under the same masks)."""
        pol, opt = self.policy, self.options
        margin = opt.commit_margin * pol.distance_unit_
        fields_ = ("demo", "index", "distance", "point", "progression", "attraction")
        cols = {f: getattr(q, f).copy() for f in fields_}
        bonus = np.zeros(q.distance.shape)
        changed = False
        for row, b in enumerate(envs):
            p = int(self._dominant[b])
            if p < 0 or (demo_mask is not None and not demo_mask[row, p]):
                continue
            slot = np.flatnonzero(cols["demo"][row] == p)
            if slot.size == 0:  # p's own nearest point, under the row's restrictions
                only = np.zeros((1, pol.demos_.n_episodes), dtype=bool)
                only[0, p] = True
                sm = None if state_mask is None else state_mask[row : row + 1]
                ex = None if exclude is None else exclude[row : row + 1]
                one = pol.query(Xq[row : row + 1], state_mask=sm, demo_mask=only, exclude=ex)
                live = cols["demo"][row] >= 0
                if one.demo[0, 0] < 0 or not live.any():
                    continue
                worst = int(np.argmax(np.where(live, cols["distance"][row], -np.inf)))
                if one.distance[0, 0] - margin >= cols["distance"][row, worst]:
                    continue
                for f in fields_:
                    cols[f][row, worst] = getattr(one, f)[0, 0]
                slot = np.array([worst])
            bonus[row, slot[0]] = margin
            changed = True
        if not changed:
            return q
        nearer = np.where(cols["demo"] >= 0, cols["distance"] - bonus, np.inf)
        weight, action = pol.composed(nearer, cols["progression"], cols["attraction"])
        return Query(weight=weight, action=action, **cols)

    def _count_switches(self, q: Query, envs) -> None:
        """The dominant demo of each queried env; a change from its last query counts
        (not in a stateless batch of states: its rows are no envs)."""
        if q.demo.size == 0 or not self._stateful:
            return
        rows = self._all_envs if len(envs) == self.n_envs else np.arange(len(envs))
        top = q.demo[rows, q.weight.argmax(1)]
        at = self._at(envs)
        last = self._dominant[at]
        self._switches[at] += (last >= 0) & (top != last)
        self._dominant[at] = top

    def _watch_stalls(self, X, u) -> None:
        """Stall escape (see the module doc): per env, the actuated features' motion
        over the last N steps against the motion its actions asked for."""
        opt, d = self.options, self.policy.demos_
        cols = d.actuated[d.observed]
        for b in range(self.n_envs):
            self._moved[b].append(X[b, cols].copy())
            self._asked[b].append(float(np.linalg.norm(u[b][d.observed])))
            if len(self._moved[b]) <= opt.stall_steps:
                continue
            asked = sum(self._asked[b])
            moved = float(np.linalg.norm(self._moved[b][-1] - self._moved[b][0]))
            if not (asked > 0 and moved < opt.stall_ratio * asked):
                continue
            j = int(np.argmax(self.step_weight[b]))
            kappa = int(np.rint(self.step_flat[b, j]))
            e = int(np.searchsorted(d.starts, kappa, side="right") - 1)
            lo = max(int(d.starts[e]), kappa - opt.stall_window)
            hi = min(int(d.ends[e]), kappa + opt.stall_window + 1)
            self._stall_ex[b] = np.arange(lo, hi, dtype=np.int64)
            self._stall_until[b] = self._t[b] + 1 + opt.stall_exclude_steps
            self._stalls[b] += 1
            self._moved[b].clear()
            self._asked[b].clear()
            self._phase_forced[b] = True  # the next step searches, without that stretch

    def episode_counts(self, env_id: int) -> dict:
        """What the runtime counted in env `env_id`'s episode: `dominant_switches` (the
        dominant demo changed between queries) and, with stall escape on, `stalls`."""
        if self._act_only:
            return {}
        out = {"dominant_switches": int(self._switches[env_id])}
        if self.options.stall_steps > 0:
            out["stalls"] = int(self._stalls[env_id])
        return out

    def _follow_nearest_state(self, X, q: Query, envs, rows) -> np.ndarray:
        """The authors' horizon at a query: the single nearest demo state (the search's
        first column), its flows alone (weight 1), its demo planned for H steps."""
        d = self.policy.demos_
        flat = np.rint(q.index[:, 0] + d.starts[q.demo[:, 0]])
        _, prog, attr = self.policy.flows(X[envs], flat[:, None])
        kappa = (flat - d.starts[q.demo[:, 0]])[:, None]  # the state followed, not its segment
        self._note(rows, demo=q.demo[:, :1], index=kappa, distance=q.distance[:, :1],
                   weight=np.ones((envs.size, 1)), progression=prog, attraction=attr)  # fmt: skip
        self.step_flat[rows] = 0.0
        self.step_weight[rows] = 0.0
        self.step_flat[rows, 0], self.step_weight[rows, 0] = flat, 1.0
        self._plan(envs, q.demo[:, :1], flat[:, None], np.ones((envs.size, 1)))
        for row, b in enumerate(envs):
            self._followed[b].append(int(flat[row]))
        return (prog + attr)[:, 0]

    def _follow(self, X, envs) -> np.ndarray:
        """Advance κ by `plan_rate` samples per step (one by default) along the planned
        demos (no new search): a rate above 1 plays the demos faster than they were
        recorded, as when a demonstrator was slower than the env's step limit allows.
        Every following env at once (its empty slots weigh 0)."""
        pol = self.policy
        d = pol.demos_
        rate = float(self.options.plan_rate)
        demo = self._plan_demo[envs]
        used = demo >= 0
        on = np.maximum(demo, 0)  # an empty slot reads demo 0, weighted 0
        h = self._phase[envs].astype(np.float64)[:, None]  # steps since the query
        flat = np.minimum(self._plan_flat[envs] + h * rate, d.ends[on] - 1.0)
        flat = np.where(used, flat, 0.0)
        Xf = X[envs]
        point, prog, attr = pol.flows(Xf, flat)
        w = self._plan_weight[envs]
        if self._rec is not None:
            dist = pol.metric_.distance(Xf[:, None, :], point)
            self._note(envs, demo=demo, index=np.where(used, flat - d.starts[on], np.nan),
                       distance=np.where(used, dist, np.nan), weight=w,
                       progression=np.where(used[..., None], prog, 0.0),
                       attraction=np.where(used[..., None], attr, 0.0))  # fmt: skip
        self.step_flat[envs], self.step_weight[envs] = flat, w
        if self._authors_horizon:  # a followed state is not searched again
            for row, b in enumerate(envs):
                self._followed[b].append(int(flat[row, 0]))
        return compose(w, prog + attr)
