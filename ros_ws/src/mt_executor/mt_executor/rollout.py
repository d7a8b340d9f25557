"""BatchRollout: run one data-collection batch of template episodes, one control tick a call.

A pure state machine (no ROS, no simulator): whoever owns the robot or the simulator asks
`BatchRollout.reset_request` for the batch's initial states and pushes, then calls
`BatchRollout.act` with each new observation and applies the torques it returns, until
`BatchRollout.done`. The executor node does this through topics; tests and scripts can
drive it with `mt_sim.dynamics` directly.

Each environment e of the batch runs its own episode (an `EpisodeSpec`: start condition,
greedy or not) as a sequence of templates (paper section 2):

1. at a decision point sigma_k it builds every template's state from the observation,
   asks the policy for a template m_p in A(sigma_k) and its parameters theta_p (the
   template runs them clipped to its bounds; the transition and the episode summary keep
   the policy's draw);
2. every tick it commands u_p(s, t; theta_p), clipped to the torque limits, and
   accumulates the discounted reward (quadrature: `mt_executor.smdp`);
3. when c_p(s, t; theta_p) holds after a tick (or the robot fell, or the state diverged) it
   records the SMDP transition and either decides again or ends the episode, writes the
   episode summary, and from then on commands zero torque while the others finish. An
   episode that reaches the task's time limit (`Task.time_limit`, the flat baseline's
   horizon) ends too, but its last transition stays non-terminal (``truncated``, with its
   next allowed set), so the learner bootstraps from where it stopped.

Envs are grouped by their current template, so each template's policy and termination are
evaluated once per tick for all envs running it; the per-tick path has no Python loop over
environments (only over the few templates). The rest of a tick, the rewards, returns,
divergence checks and torque limits of all envs, is one compiled call each way
(`mt_executor.accounting`). Loops over envs happen only at template ends.

Timing (lockstep, zero-order hold): observation x_k arrives, the torque a_k is returned and
applied during [t_k, t_k + dt); the next call brings x_{k+1} and the torque that was really
applied (after the limits), which is what the reward's torque term and the next template's
u_t use. The first call of a batch is the observation right after the reset (and push).

Divergence: a non-finite state or a joint speed above the task's ``divergence_velocity``
ends the episode; its last transition is kept, marked ``diverged`` (and terminal), so the
learner can drop it knowingly. Such a state at a decision (the first state of a batch) ends
the episode at once, before any torque acts on it.
"""
from __future__ import annotations

import dataclasses
import pathlib
from typing import Sequence

import numpy as np

from mt_executor import accounting, smdp
from mt_executor.smdp import EpisodeRecord, TransitionRecord
from mt_executor.tasks.task import EpisodeSpec, Task
from mt_executor.templates import TIME_EPS


#: [-] an applied torque beyond this many times its limit is a broken driver's reading (a
#: real actuator may overshoot its limit a little, a simulator never does); its reward
#: would be absurd, and the learner refuses absurd records
BROKEN_TORQUE = 2.0


def batch_rng(seed: int, batch_id: int, evaluation: bool = False) -> np.random.Generator:
    """The random stream of one batch: (seed, batch id[, 1 for the final evaluation]).

    Every batch has a stream of its own, so a resumed run draws exactly what an
    uninterrupted one would, whoever drives the rollout (the executor node or a pure loop).
    """
    key = [int(seed), int(batch_id)] + ([1] if evaluation else [])
    return np.random.default_rng(np.random.SeedSequence(key))


class InitialPolicy:
    """The task's initial distributions as a policy (used before a learned one exists).

    Template: uniform over the allowed set A(sigma_k), for greedy episodes too (before
    learning there is no value to prefer one template over another). Parameters: drawn
    from each template's initial Gaussian N(init_mean, diag(init_std^2)), clipped to the
    bounds; greedy episodes take the mean. Same `select` signature as
    `mt_learner.policy.Policy`.
    """

    version = 0

    def __init__(self, task: Task):
        self.task = task

    def select(self, states_by_template: dict, allowed: np.ndarray, greedy: np.ndarray,
               rng: np.random.Generator):
        """(templates (b,), list of b parameter arrays) for b deciding environments."""
        allowed = np.asarray(allowed, dtype=bool)
        greedy = np.asarray(greedy, dtype=bool)
        b = allowed.shape[0]
        if not allowed.any(axis=1).all():
            raise ValueError('every deciding environment needs at least one allowed template')
        keys = np.where(allowed, rng.random(allowed.shape), -1.0)
        templates = np.argmax(keys, axis=1)
        params: list = [None] * b
        for p in np.unique(templates):
            rows = np.flatnonzero(templates == p)
            theta = self.task.templates[p].sample_initial(rng, rows.size, greedy[rows])
            for row, value in zip(rows, theta):
                params[row] = value
        return templates, params


@dataclasses.dataclass
class ResetRequest:
    """Initial states and pushes of a batch: position, velocity (B, n), push (B,) [N s]."""

    position: np.ndarray
    velocity: np.ndarray
    push: np.ndarray


@dataclasses.dataclass
class GreedyTrajectory:
    """The per-tick trajectory of a greedy episode (for greedy_rollout*.csv).

    Row i: time t_i since the episode start [s], the template running, the state at the
    start of the tick (q [rad], dq [rad/s]) and the torque commanded for the tick [N m].
    """

    env_index: int
    episode_id: int
    condition: str
    t: np.ndarray
    template: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    u: np.ndarray


def write_rollout_csv(path, trajectory: GreedyTrajectory) -> pathlib.Path:
    """Write ``t,template,q1[,q2],dq1[,dq2],u1[,u2]``, one row per control tick.

    ``template`` is the template id (its index in the task, e.g. 3 for m3).
    """
    path = pathlib.Path(path)
    n = trajectory.q.shape[1]
    header = ['t', 'template'] + [f'q{j + 1}' for j in range(n)] + \
        [f'dq{j + 1}' for j in range(n)] + [f'u{j + 1}' for j in range(n)]
    data = np.column_stack([trajectory.t, trajectory.template, trajectory.q, trajectory.dq,
                            trajectory.u])
    fmt = ['%.4f', '%d'] + ['%.9g'] * (3 * n)
    tmp = path.with_name(path.name + '.tmp')
    np.savetxt(tmp, data, delimiter=',', header=','.join(header), comments='', fmt=fmt)
    tmp.replace(path)
    return path


def write_rollouts(folder, task: Task, trajectories) -> list[pathlib.Path]:
    """greedy_rollout*.csv of each trajectory in ``folder`` (`Task.rollout_file_name`),
    except those of held-out conditions."""
    names = [(task.rollout_file_name(t.condition), t) for t in trajectories]
    return [write_rollout_csv(pathlib.Path(folder) / name, t) for name, t in names if name]


class BatchRollout:
    """One batch of episodes as a tick-by-tick state machine (see the module docstring).

    Parameters
    ----------
    task : Task
    policy : object with ``select(states_by_template, allowed, greedy, rng)``
        `InitialPolicy` or a learned `mt_learner.policy.Policy`; its ``version``
        attribute (0 if absent) is recorded unless ``policy_version`` is given.
    specs : sequence of EpisodeSpec
        One per environment (``task.episode_specs()``).
    rng : numpy.random.Generator
        All exploration noise of the batch comes from it.
    batch_id, first_episode_id : int
        Bookkeeping: episode ids are ``first_episode_id + env_index``.
    control_period : float, optional
        [s] tick length; defaults to the task's.
    record_greedy : bool
        Keep the per-tick trajectories of greedy episodes (`pop_trajectories`).
    """

    def __init__(self, task: Task, policy, specs: Sequence[EpisodeSpec],
                 rng: np.random.Generator, *, batch_id: int = 0, first_episode_id: int = 0,
                 policy_version: int | None = None, control_period: float | None = None,
                 record_greedy: bool = True):
        self.task = task
        self.policy = policy
        self.specs = list(specs)
        if not self.specs:
            raise ValueError('a batch needs at least one episode')
        # drawn first, so that a random task's starts depend on the seed and batch alone
        self._starts = task.start_states(self.specs, rng)
        self.rng = rng
        self.batch_id = int(batch_id)
        self.first_episode_id = int(first_episode_id)
        self.policy_version = int(getattr(policy, 'version', 0) if policy_version is None
                                  else policy_version)
        self.dt = float(task.control_period if control_period is None else control_period)
        self._tick_weight = smdp.tick_weight(self.dt, task.beta)
        self.record_greedy = bool(record_greedy)
        self._fallback = InitialPolicy(task)
        #: how many choices of the policy were invalid and replaced by the initial policy
        self.policy_errors = 0

        B, n = len(self.specs), task.num_joints
        self.num_envs, self.num_joints = B, n
        self._torque_limit = np.broadcast_to(np.asarray(task.torque_limit, dtype=float),
                                             (n,)).copy()
        self._broken_torque = BROKEN_TORQUE * self._torque_limit
        self.greedy = np.array([s.greedy for s in self.specs], dtype=bool)
        self._template = np.full(B, -1, dtype=np.int64)    # running template, -1: none
        self._theta = np.zeros((B, task.max_params))        # its parameters (padded)
        self._ticks = np.zeros(B, dtype=np.int64)           # ticks done in the template
        self._u_start = np.zeros((B, n))                    # u_t when it began
        self._reward = np.zeros(B)                          # discounted integral so far
        self._state_cost = np.zeros(B)                      # -c1 |x_k|^2 of the tick running
        self._sigma = np.zeros(B)                           # decision time sigma_k [s]
        self._episode_ticks = np.zeros(B, dtype=np.int64)   # ticks since the episode start
        self._decisions = np.zeros(B, dtype=np.int64)       # k: templates done
        self._return = np.zeros(B)                          # discounted reward up to H
        self._time_limit = task.time_limit(self.greedy)     # [s] episodes stop here
        self._active = np.ones(B, dtype=bool)               # episode still running
        self._unfinished = B                                # episodes running (`done`)
        self._commanded = np.zeros((B, n))
        self._decision_state: list = [None] * B
        self._sequence: list[list[int]] = [[] for _ in range(B)]
        self._params: list[list[np.ndarray]] = [[] for _ in range(B)]
        self._num_transitions = np.zeros(B, dtype=np.int64)
        self._fell = np.zeros(B, dtype=bool)
        self._diverged = np.zeros(B, dtype=bool)
        self._started = False
        self._transitions: list[TransitionRecord] = []
        self._episodes: list[EpisodeRecord] = []
        self._trajectories: list[GreedyTrajectory] = []
        self._greedy_idx = np.flatnonzero(self.greedy) if self.record_greedy else np.zeros(0, int)
        self._traj_chunks: list[tuple] = []
        self._groups: list | None = None  # see _running_groups
        self.ticks = 0  #: act() calls answered so far

    # -- the interface -------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """True when every episode of the batch has ended."""
        return self._started and self._unfinished == 0

    @property
    def episodes_in_batch(self) -> int:
        return self.num_envs

    def reset_request(self) -> ResetRequest:
        """The batch's initial joint states and pushes (`Task.start_states`)."""
        position, velocity, push = (x.copy() for x in self._starts)
        return ResetRequest(position=position, velocity=velocity, push=push)

    def act(self, q, dq, fallen=None, applied_effort=None) -> np.ndarray:
        """Torques (B, n) [N m] for the observation (q, dq) (B, n) of every environment.

        ``fallen`` (B,) bool: a joint limit was left (from the simulator/robot);
        ``applied_effort`` (B, n): the torque really applied during the last tick (None:
        the torque this object commanded). Finished environments get zero torque.
        """
        B, n = self.num_envs, self.num_joints
        # copies, contiguous and writable, as the compiled accounting takes them
        q = np.array(q, dtype=float).reshape(B, n)
        dq = np.array(dq, dtype=float).reshape(B, n)
        fallen = (np.zeros(B, dtype=bool) if fallen is None
                  else np.array(fallen, dtype=bool).reshape(B))
        applied = (self._commanded if applied_effort is None
                   else np.array(applied_effort, dtype=float).reshape(B, n))
        if not self._started:
            self._started = True
            self._decide(np.arange(B), q, dq, np.zeros((B, n)), self.task.start_allowed(B))
        else:
            self._after_tick(q, dq, fallen, applied)
        u = self._torques(q, dq)
        self.ticks += 1
        return u

    @property
    def has_records(self) -> bool:
        """True when `pop_transitions` or `pop_episodes` has something (cheap, every tick)."""
        return bool(self._transitions or self._episodes)

    def pop_transitions(self) -> list[TransitionRecord]:
        """Transitions recorded since the last call, in completion order."""
        out, self._transitions = self._transitions, []
        return out

    def pop_episodes(self) -> list[EpisodeRecord]:
        """Episode summaries recorded since the last call."""
        out, self._episodes = self._episodes, []
        return out

    def pop_trajectories(self) -> list[GreedyTrajectory]:
        """Trajectories of greedy episodes that ended since the last call."""
        out, self._trajectories = self._trajectories, []
        return out

    # -- one tick --------------------------------------------------------------------------
    def _after_tick(self, q, dq, fallen, applied) -> None:
        task, dt = self.task, self.dt
        # The tick just finished: rate at its start (state cost stored when it was
        # commanded, torque cost of what was applied), integrated exactly against the
        # discount over the tick (smdp module doc), into the template's reward and, up to
        # the horizon, the episode's return. A non-finite applied torque, or one beyond
        # BROKEN_TORQUE times its limit (a broken driver), ends the episode as diverged; it is
        # priced as the commanded torque, so rewards and returns stay finite and plausible.
        applied, finite, fell, diverged = accounting.close_tick(
            self._active, q, dq, applied, self._commanded, fallen, self._state_cost,
            self._reward, self._return, self._ticks, self._episode_ticks, task.c2,
            task.beta, dt, self._tick_weight, task.eval_horizon - TIME_EPS,
            task.divergence_velocity, self._broken_torque)
        ended = diverged | fell
        elapsed = self._ticks * dt
        for p, rows in self._running_groups():
            if not finite[rows].all():
                rows = rows[finite[rows]]
            tmpl = task.templates[p]
            ended[rows] |= tmpl.done(q[rows], dq[rows], elapsed[rows],
                                     self._theta[rows, :tmpl.num_params])
        if task.fall_penalty is not None and fell.any():
            # one-off penalty at the instant the fall is seen, discounted from sigma_k
            self._reward[fell] += smdp.fall_reward(task.fall_penalty, elapsed[fell], task.beta)
            t_fall = self._episode_ticks[fell] * dt
            self._return[fell] += np.where(t_fall <= task.eval_horizon + TIME_EPS,
                                           smdp.fall_reward(task.fall_penalty, t_fall, task.beta),
                                           0.0)
        if ended.any():
            self._close(np.flatnonzero(ended), q, dq, applied, fell, diverged)

    def _torques(self, q, dq) -> np.ndarray:
        task = self.task
        u = np.zeros((self.num_envs, self.num_joints))
        run = self._active
        elapsed = self._ticks * self.dt
        for p, rows in self._running_groups():
            tmpl = task.templates[p]
            u[rows] = tmpl.torque(q[rows], dq[rows], elapsed[rows],
                                  self._theta[rows, :tmpl.num_params], self._u_start[rows])
        # (a non-finite state costs nothing: its episode ends as diverged after this tick)
        self._state_cost = accounting.finish_torques(u, run, q, self._torque_limit, task.c1)
        if self._greedy_idx.size:
            g = self._greedy_idx[run[self._greedy_idx]]
            if g.size:
                self._traj_chunks.append((g, self._episode_ticks[g] * self.dt,
                                          self._template[g].copy(), q[g].copy(), dq[g].copy(),
                                          u[g].copy()))
        self._commanded = u
        return u

    def _running_groups(self) -> list[tuple[int, np.ndarray]]:
        """(template id, rows of the active envs running it), by id; recomputed only after a
        decision or an episode end, not every tick."""
        if self._groups is None:
            run = np.flatnonzero(self._active)
            ids = self._template[run]
            self._groups = [(int(p), run[ids == p]) for p in np.unique(ids)]
        return self._groups

    # -- decisions and template ends -----------------------------------------------------
    def _decide(self, envs: np.ndarray, q, dq, u_last, allowed: np.ndarray) -> None:
        """Choose template and parameters for ``envs`` (decision point sigma_k) among the
        ``allowed`` (len(envs), P) templates."""
        task = self.task
        states = task.template_states(q[envs], dq[envs], u_last[envs])
        greedy = self.greedy[envs]
        # a diverged state (not finite, or a joint too fast) never reaches the policy (its
        # kernels may not survive it): such an env takes the fallback's choice for its record
        # and ends at once (below)
        finite = np.all([np.isfinite(s).all(axis=1) for s in states.values()], axis=0) & \
            (np.abs(dq[envs]) <= task.divergence_velocity).all(axis=1)
        templates = np.zeros(envs.size, dtype=np.int64)
        params: list = [None] * envs.size
        if finite.any():
            rows = np.flatnonzero(finite)
            # an open-loop plan (`mt_executor.open_loop`) needs to know whose decision it is
            which = ({'envs': envs[rows]} if getattr(self.policy, 'per_environment', False)
                     else {})
            try:
                chosen, chosen_params = self.policy.select(
                    {p: s[rows] for p, s in states.items()}, allowed[rows], greedy[rows],
                    self.rng, **which)
                chosen = np.asarray(chosen, dtype=np.int64).reshape(-1)
            except Exception:  # noqa: BLE001 -- a broken policy's failure: fall back (below)
                chosen, chosen_params = np.zeros(0, dtype=np.int64), []
            if chosen.shape != (rows.size,) or len(chosen_params) != rows.size:
                chosen, chosen_params = np.full(rows.size, -1), [None] * rows.size
            templates[rows] = chosen
            for j, row in enumerate(rows):
                params[row] = chosen_params[j]
        ok_id = (templates >= 0) & (templates < task.num_templates)
        bad = ~finite | ~ok_id
        bad[ok_id] |= ~allowed[np.flatnonzero(ok_id), templates[ok_id]]
        for i in np.flatnonzero(~bad):
            theta = np.asarray(params[i], dtype=float).reshape(-1)
            # a NaN would stay in the record, which the learner refuses (an inf is clipped)
            if theta.size != task.templates[templates[i]].num_params or \
                    np.isnan(theta).any():
                bad[i] = True
        if bad.any():  # a broken policy must not stop a robot mid-batch: fall back
            self.policy_errors += int((bad & finite).sum())
            rows = np.flatnonzero(bad)
            sub = {p: s[rows] for p, s in states.items()}
            fb_t, fb_p = self._fallback.select(sub, allowed[rows], greedy[rows], self.rng)
            for j, row in enumerate(rows):
                templates[row] = fb_t[j]
                params[row] = fb_p[j]
        for j, e in enumerate(envs):
            p = int(templates[j])
            tmpl = task.templates[p]
            # the template runs theta clipped to its bounds; the data keep the draw, at most
            # one range off (beyond that a draw is a broken policy's)
            drawn = np.asarray(params[j], dtype=float).reshape(-1)
            theta = tmpl.clip(drawn.reshape(1, -1))[0]
            span = tmpl.upper - tmpl.lower
            drawn = np.clip(np.where(np.isfinite(drawn), drawn, theta), tmpl.lower - span,
                            tmpl.upper + span)
            self._template[e] = p
            self._theta[e] = 0.0
            self._theta[e, :theta.size] = theta
            self._decision_state[e] = np.asarray(states[p][j], dtype=float).copy()
            self._sequence[e].append(p)
            self._params[e].append(drawn)
        self._groups = None
        self._ticks[envs] = 0
        self._u_start[envs] = u_last[envs]
        self._reward[envs] = 0.0
        self._sigma[envs] = self._episode_ticks[envs] * self.dt
        if not finite.all():
            self._end_unknown(envs[~finite], q, dq, u_last)

    def _end_unknown(self, envs: np.ndarray, q, dq, u_last) -> None:
        """End the episodes of ``envs`` at their decision, diverged: their state is not
        finite or has a joint faster than the task's divergence_velocity, so no template may
        act on it. The next tick's state cannot say so (a sensor's glitch may pass), and the
        learner refuses such records not marked diverged, which would leave the batch
        incomplete."""
        diverged = np.zeros(self.num_envs, dtype=bool)
        diverged[envs] = True
        self._close(envs, q, dq, u_last, np.zeros(self.num_envs, dtype=bool), diverged)

    def _close(self, envs: np.ndarray, q, dq, applied, fell, diverged) -> None:
        """Record the transitions of ``envs`` whose template just ended; decide or finish."""
        task = self.task
        prev = self._template[envs]
        count = self._decisions[envs] + 1
        elapsed = self._episode_ticks[envs] * self.dt
        nxt = task.allowed_after(prev, count, elapsed)
        terminal = (~nxt.any(axis=1) | fell[envs] | diverged[envs]
                    | np.array([task.templates[p].terminal for p in prev], dtype=bool))
        truncated = ~terminal & (elapsed >= self._time_limit[envs] - TIME_EPS)
        again = []  # rows of envs that decide again
        for j, e in enumerate(envs):
            allowed = () if terminal[j] else tuple(int(i) for i in np.flatnonzero(nxt[j]))
            end = (q[e:e + 1], dq[e:e + 1], applied[e:e + 1])
            next_states = np.concatenate([np.zeros(0)] + [task.templates[k].state(*end)[0]
                                                          for k in allowed])
            self._transitions.append(TransitionRecord(
                batch_id=self.batch_id, episode_id=self.first_episode_id + int(e),
                env_index=int(e), decision_index=int(self._decisions[e]),
                policy_version=self.policy_version, template_id=int(prev[j]),
                greedy=bool(self.greedy[e]), state=self._decision_state[e],
                params=self._params[e][-1].copy(),
                reward=float(self._reward[e]), duration=float(self._ticks[e] * self.dt),
                start_time=float(self._sigma[e]), next_position=q[e].copy(),
                next_velocity=dq[e].copy(), next_last_effort=applied[e].copy(),
                next_allowed=allowed, next_states=next_states,
                terminal=bool(terminal[j]), fallen=bool(fell[e]), diverged=bool(diverged[e]),
                truncated=bool(truncated[j])))
            self._decisions[e] += 1
            self._num_transitions[e] += 1
            self._fell[e] |= fell[e]
            self._diverged[e] |= diverged[e]
            if terminal[j] or truncated[j]:
                self._finish(int(e))
            else:
                again.append(j)
        if again:
            self._decide(envs[again], q, dq, applied, nxt[again])

    def _finish(self, e: int) -> None:
        self._active[e] = False
        self._unfinished -= 1
        spec = self.specs[e]
        self._episodes.append(EpisodeRecord(
            batch_id=self.batch_id, episodes_in_batch=self.num_envs,
            episode_id=self.first_episode_id + e, env_index=e,
            policy_version=self.policy_version, greedy=spec.greedy, condition=spec.condition,
            episode_return=float(self._return[e]),
            duration=float(self._episode_ticks[e] * self.dt),
            template_sequence=list(self._sequence[e]), params=list(self._params[e]),
            num_transitions=int(self._num_transitions[e]), fallen=bool(self._fell[e]),
            diverged=bool(self._diverged[e])))
        self._template[e] = -1
        self._groups = None
        if self.greedy[e] and self.record_greedy:
            self._trajectories.append(self._collect_trajectory(e))

    def _collect_trajectory(self, e: int) -> GreedyTrajectory:
        rows = [(c[1][m], c[2][m], c[3][m], c[4][m], c[5][m])
                for c in self._traj_chunks for m in [c[0] == e] if m.any()]
        n = self.num_joints
        if rows:
            t, tmpl, q, dq, u = (np.concatenate(x) for x in zip(*rows))
        else:
            t, tmpl, q, dq, u = (np.zeros(0), np.zeros(0, int), np.zeros((0, n)),
                                 np.zeros((0, n)), np.zeros((0, n)))
        return GreedyTrajectory(env_index=e, episode_id=self.first_episode_id + e,
                                condition=self.specs[e].condition, t=t, template=tmpl,
                                q=q.reshape(-1, n), dq=dq.reshape(-1, n), u=u.reshape(-1, n))
