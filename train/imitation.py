"""Pre-training an SB3 policy by imitation of a scripted expert (DAgger), before or instead of PPO.

The expert is one of the baselines (``exact`` by default: the closed-form inverse of the attitude model). Round
0 rolls out the expert; each later round rolls out the current policy (its deterministic action, with a
probability ``beta`` of executing the expert's instead) while the expert labels every observation it sees, and
the policy is refitted on everything collected so far (DAgger: Ross, Gordon and Bagnell, 2011). The policy is a
SB3 ``MlpPolicy`` (or the exactly symmetric ``MirrorMlpPolicy`` of ``wheelleg.train.symmetric``) and the
observation statistics go into a VecNormalize, so the result is an ordinary SB3
model: PPO can fine-tune it, ``wheelleg export`` exports it, ``policy:PATH`` evaluates it. Every labelled sample
also enters mirrored left-right (``mirror``), which makes the learnt policy nearly symmetric like the expert
(``MirrorMlpPolicy`` is symmetric by construction), and the statistics are made exactly mirror-symmetric.
Optionally, counterfactual samples (``counterfactual_prob``) add visited observations with a random left-right
asymmetry, labelled by what the expert would answer from the same state (``Controller.counterfactual``), and
counterfactual pairs (``pair_prob``) fit how the policy's answer changes with such an asymmetry to how the
expert's does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import numpy as np

from wheelleg_env.geometry import MIRROR_LEGS


@dataclass
class ImitationConfig:
    """DAgger imitation of a baseline before RL; each field is a ``wheelleg train --imitation-<field>`` flag and a
    key of a recipe's ``imitation`` section."""

    expert: str = field(default="exact", metadata={"aliases": ("--imitate",)})
    """Baseline controller to imitate (giving it turns DAgger imitation on; PPO only)."""
    expert_params: dict | None = None
    """Keyword parameters of the expert (``wheelleg.baselines.make_controller``), e.g. ``{"twist_integral_s": None}``."""
    steps_per_round: int = field(default=20_000, metadata={"aliases": ("--imitation-steps",)})
    """Env steps collected per DAgger round (over all workers)."""
    rounds: int = 4
    """DAgger rounds after the expert round."""
    beta: float = 0.3
    """Probability of executing the expert's action in a DAgger round (keeps episodes on track early on)."""
    fit_steps: int = 3000
    """Gradient steps per refit in the intermediate rounds (their policy only has to visit the right states)."""
    final_fit_steps: int = 20_000
    """Gradient steps of the last refit, with the learning rate decayed (cosine) to 1% for a precise fit."""
    batch_size: int = 1024
    """Minibatch size of the imitation fits."""
    learning_rate: float = 1e-3
    """Adam learning rate of the imitation fits (decayed in the last one)."""
    saturated_weight: float = 1.0
    """Loss weight of the samples where the expert saturates a cylinder (|action| > 0.95): the rare moments when
    the terrain asks for more than the speed limit, where how the speed is shared decides the peak tilt."""
    bound_loss: bool = True
    """Where the expert's command sits exactly at a speed limit (+-1), an output beyond that limit costs nothing:
    the env clips every action to [-1, 1], so the clipped output is what runs, and the fit need not spend its
    precision on landing exactly on 1.0 (an output of 0.97 there loses 3% of the speed the expert asked for)."""
    antisymmetric_weight: float = 1.0
    """Loss weight of the left-right antisymmetric part of the error, ``(e - M e) / 2`` with ``M`` the action
    mirror (the symmetric part ``(e + M e) / 2`` keeps weight 1; the two are orthogonal, so 1 is the plain
    squared error). The antisymmetric part drives roll on a course that is level across: small in the labels,
    it is what the paper course's roll depends on."""
    roll_weight: float | None = None
    """Loss weight of the roll mode of the antisymmetric error (right legs against left), apart from its twist
    mode (which keeps ``antisymmetric_weight``); None = ``antisymmetric_weight``. Roll on the paper course
    comes from this mode; the twist mode only shifts load between the diagonals."""
    counterfactual_prob: float = 0.0
    """Per worker and env step, the probability of one sample more: the observation with a random left-right
    antisymmetric perturbation (:data:`COUNTERFACTUAL_SD`), labelled by what the expert would answer to it in
    the same state (``Controller.counterfactual``). Rollouts seldom show the student the asymmetries of a
    course that is level across, and the fit then picks up asymmetric answers the expert never gives (to the
    wheel loads' diagonal swings, say, which the expert answers by twist alone); these samples show it both how
    the expert answers and what it ignores."""
    counterfactual_sd: dict | None = None
    """Standard deviations of the counterfactual perturbations by observation field, over
    :data:`COUNTERFACTUAL_SD` (SI units: rad, m, N), e.g. ``{"roll": 0.005}`` for 0.29 deg; a field not named keeps
    its default, and 0 leaves a field unperturbed."""
    counterfactual_held: float = 0.0
    """Share of the counterfactual samples (and pairs) whose perturbation also moves the filtered copies of the
    observation by its whole size (an asymmetry that has lasted); the others enter as just measured (each
    filtered copy moves by its filter's share)."""
    pair_prob: float = 0.0
    """Per worker and env step, the probability of one counterfactual *pair*: the visited observation and a
    copy with an antisymmetric perturbation of random scale ``s`` (log-uniform in ``[pair_scale_min, 1]`` times
    :data:`COUNTERFACTUAL_SD`). The loss fits the change of the policy's answer between the two to the change
    of the expert's, divided by ``s`` (:func:`pair_squared_error`): a match of the derivatives (Sobolev training,
    Czarnecki et al., 2017). A plain sample's error holds the error at the visited state as well, which
    swamps a small perturbation's effect; the difference cancels it, so the fit learns how the expert answers
    small asymmetries (the paper course's) and what it ignores (wheel-load differences inside its twist
    deadband). Pairs where the expert commands near a speed limit (|action| > 0.95) are left out: the limit
    cuts its answer there."""
    pair_weight: float = 3.0
    """Loss weight of the pairs' derivative error (the samples' squared error has weight 1)."""
    pair_scale_min: float = 0.05
    """Smallest scale of a pair's perturbation, as a share of :data:`COUNTERFACTUAL_SD` (in (0, 1])."""
    final_fits: int = 1
    """Number of final refits. Each starts from the same weights (the last round's, with its optimiser state)
    on the same samples, and only its minibatch order differs; the first one is the order a single fit uses.
    Every one is a candidate policy (``pretrain``'s ``on_candidate``), and the model keeps the first (with
    ``select_on``, the best in closed loop). The
    paper course's roll peaks come from single wheel impacts, so a tiny change of the weights changes them
    (four refits of one run's last round rolled it 0.0039-0.0152 deg at most): candidates at about a fifth of a
    run's cost each, chosen among in closed loop by ``select_on`` or afterwards by the benchmark."""
    select_on: tuple[str, ...] = ()
    """Validation scenarios on which the final fits are chosen among in closed loop (``wheelleg.train.selection``:
    ``course-paper``, ``course-diagonal``, ``hills-train``, all on training's terrains; needs ``final_fits`` > 1):
    each candidate runs them and the model keeps the one above ``select_reference`` on the fewest figures (max and
    RMS pitch and roll, the reference's floored at 0.05 deg), and among those the one with the lowest geometric
    mean of its figures over the reference's. Empty: the model keeps the first fit."""
    select_reference: str = "exact"
    """The controller whose figures on the validation scenarios the candidates' are divided by (``select_on``)."""
    select_max_episode_s: float | None = None
    """Shortens every validation episode of ``select_on`` to this many seconds (smoke tests); None: whole runs."""
    mirror: bool = True
    """Add the left-right mirror image of every labelled sample (the robot and the expert are symmetric), so
    the policy is symmetric too and does not roll the body on a symmetric course."""
    anticipation_labels: bool = False
    """Replace the expert's roll feedback in every label by the residual base's, keeping only the expert's
    *anticipation*: the label composes ``a_e(x) - A a_e(x_s) + A u_b(x)``, where ``a_e`` is the expert's action,
    ``u_b`` the base's, ``A u = (u - M u) / 2`` the left-right antisymmetric part (roll and twist) and ``x_s`` the
    observation with its terrain preview made mirror-symmetric (a copy of the expert answers it from the same state,
    ``Controller.counterfactual``: one solve more per labelled sample). What is left of the expert's roll and twist
    is its answer to the asymmetry of the ground *ahead*; its answer to the roll the robot already has is the
    base's. For a student whose roll and twist read only the preview and the robot's mirror-symmetric part
    (``MirrorActorCriticPolicy(antisymmetric_input=...)``): a plain label's antisymmetric part also holds the
    expert's feedback less the base's, a function of the robot's roll that such a student cannot see, and fits
    as a roll command wherever the ground is rough across. Needs a residual action and a terrain preview.
    Tried once with ``mpc`` on ``exact`` (``train/recipes/ppo-dagger-mpc-anticipation-preview.yml``; the preview
    policy's model card, nineteenth run): the labels fit well, but the controller they compose does not level (11.3 deg
    of pitch on the diagonal course, steady roll on hills): an MPC's anticipation is planned with its own feedback and
    does not carry over onto another controller's."""


def imitation_error(mean: Any, label: Any, bound_loss: bool = True, limit: Any = None) -> Any:
    """The fitted error (torch): ``mean - label``, zero where the expert's command sits at a limit and the
    output lies beyond it, since the env clips that output to the same limit (``bound_loss``). ``limit``: per
    element +1 / -1 where the expert commands the upper / lower speed limit, 0 elsewhere; None = where the label
    itself is at +-1 (a policy whose output is the action; a residual's label is not the expert's command)."""
    import torch as th

    err = mean - label
    if not bound_loss:
        return err
    if limit is None:
        limit = th.where(label.abs() >= 1.0, th.sign(label), th.zeros_like(label))
    return th.where((limit != 0) & (err * limit > 0), th.zeros_like(err), err)


#: Unit vector of the roll mode of the four cylinder commands (rf, lf, lr, rr): right legs against left. With the
#: twist mode (``DIAGONAL_SIGN / 2``) it spans the left-right antisymmetric actions.
ROLL_MODE = np.array([0.5, -0.5, -0.5, 0.5])


def imitation_squared_error(
    mean: Any, label: Any, bound_loss: bool = True, antisymmetric_weight: float = 1.0, roll_weight: float | None = None,
    limit: Any = None,
) -> Any:
    """Per-element squared error (torch, (n, 4)) of :func:`imitation_error`, its left-right antisymmetric part
    ``(e - M e) / 2`` weighted by ``antisymmetric_weight`` (the parts are orthogonal: weight 1 is ``e ** 2``).
    ``roll_weight`` (None = ``antisymmetric_weight``) weights the roll mode of that part (:data:`ROLL_MODE`,
    right legs against left) on its own; the rest of it is the twist mode. The rows sum to the weighted squared
    norm. ``limit``: as :func:`imitation_error`'s."""
    import torch as th

    err = imitation_error(mean, label, bound_loss, limit)
    roll_w = antisymmetric_weight if roll_weight is None else roll_weight
    if antisymmetric_weight == 1.0 and roll_w == 1.0:
        return err**2
    anti = 0.5 * (err - err[:, list(MIRROR_LEGS)])
    mode = th.as_tensor(ROLL_MODE, dtype=err.dtype)
    roll = (anti @ mode)[:, None] * mode
    return (err - anti) ** 2 + antisymmetric_weight * (anti - roll) ** 2 + roll_w * roll**2


#: Standard deviations (SI units) of the counterfactual perturbations (``ImitationConfig.counterfactual_prob``),
#: by observation field, before the left-right antisymmetric part is taken: a few times the asymmetry of a
#: course that is level across (its wheel loads swing by hundreds of newtons between the diagonals at a step).
COUNTERFACTUAL_SD: dict[str, float] = {
    "roll": math.radians(0.05),
    "roll_rate": math.radians(0.5),
    "cylinder_length": 2e-4,
    "cylinder_speed": 1e-3,
    "arm_angle": 3e-4,
    "wheel_force": 300.0,
}


def pair_squared_error(mean0: Any, mean1: Any, label_change: Any, scale: Any) -> Any:
    """Per-element squared error (torch, (n, 4)) of a counterfactual pair (``ImitationConfig.pair_prob``): the
    change of the policy's answer ``mean1 - mean0`` against the expert's ``label_change``, divided by the
    perturbation's scale ``scale`` (n,), so a small perturbation weighs as much as a large one."""
    return (((mean1 - mean0) - label_change) / scale[:, None]) ** 2


def antisymmetric_perturbation(rng: np.random.Generator, sd: np.ndarray) -> np.ndarray:
    """A random observation perturbation (base size) that the left-right mirror negates: the antisymmetric part
    ``(n - M n) / 2`` of gaussian noise ``n`` with per-value standard deviations ``sd``."""
    from wheelleg_env.sensors import mirror_observation

    n = rng.normal(0.0, 1.0, sd.shape) * sd
    return 0.5 * (n - mirror_observation(n))


def effective_counterfactual_sd(overrides: dict[str, float] | None = None) -> dict[str, float]:
    """:data:`COUNTERFACTUAL_SD` with ``overrides`` (``ImitationConfig.counterfactual_sd``) by field, checked."""
    sd = {**COUNTERFACTUAL_SD, **{str(k): v for k, v in (overrides or {}).items()}}
    counterfactual_sd_vector(sd)  # names and values checked there
    return {k: float(v) for k, v in sd.items()}


def counterfactual_sd_vector(sd: dict[str, float] | None = None) -> np.ndarray:
    """:data:`COUNTERFACTUAL_SD` (or ``sd``) laid out as one observation (zero for fields not named)."""
    from wheelleg_env.sensors import OBS_LAYOUT

    sd = COUNTERFACTUAL_SD if sd is None else sd
    unknown = set(sd) - set(OBS_LAYOUT.slices)
    if unknown:
        raise ValueError(f"unknown observation fields {sorted(unknown)}; fields: {list(OBS_LAYOUT.slices)}")
    out = np.zeros(OBS_LAYOUT.size)
    for name, value in sd.items():
        number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
        if not (number and value >= 0 and np.isfinite(value)):
            raise ValueError(f"counterfactual sd of {name!r} must be a finite number >= 0; got {value!r}")
        out[OBS_LAYOUT.slices[name]] = value
    return out


class Collected(NamedTuple):
    """What one DAgger round collected (:func:`_collect`): observations, the policy's labels (the expert's
    actions, or with a residual action the residuals that compose them), per label element the expert's limit
    (+1 / -1 where it commands the upper / lower speed limit, else 0) and whether it commands near a limit
    (|action| > 0.95), the counterfactual pairs ``(x0, x1, label_change, scale)``, and the number of steps where
    the local base controller's action differed from the one the env composed with (0 unless their states
    diverged)."""

    obs: np.ndarray
    labels: np.ndarray
    pairs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    limits: np.ndarray
    saturated: np.ndarray
    base_mismatch_steps: int = 0


class _Perturbation:
    """Counterfactual perturbations of observations: the :func:`antisymmetric_perturbation` of the env's own
    values (the first ``base``), lifted into their filtered copies (each moves by its filter's share) or, a
    share ``held_share`` of the time, held (each moves by the whole perturbation, as if it had lasted)."""

    def __init__(self, filt: Any, base: int, sd: np.ndarray | None, held_share: float, rng: np.random.Generator):
        self.lift = np.concatenate([[1.0], filt.spec.alphas]) if filt is not None else np.ones(1)
        self.held = np.ones_like(self.lift)
        self.base, self.sd, self.held_share, self.rng = base, sd, held_share, rng

    def delta(self) -> np.ndarray:
        """A random perturbation of the env's own values (base size)."""
        return antisymmetric_perturbation(self.rng, self.sd)

    def apply(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """A copy of ``x`` with ``delta`` added, lifted into the filtered copies (or held, ``held_share``)."""
        x = x.copy()
        x[: len(self.lift) * self.base] += np.kron(self.held if self.rng.random() < self.held_share else self.lift,
                                                   delta)
        return x


class _Labeller:
    """The labels of one rollout: the experts (one per worker) answer the observations, with a residual action
    local copies of its base (``bases``, one per worker) too, and a label is the expert's action or the residual
    that composes it on the base's (``anticipation``: with the expert's roll and twist feedback replaced by the
    base's)."""

    def __init__(self, experts: list, bases: list, residual: Any, expert_obs: Callable[[np.ndarray], np.ndarray],
                 anticipation: bool, preview_size: int):
        self.experts, self.bases, self.residual, self.expert_obs = experts, bases, residual, expert_obs
        self.anticipation, self.preview_size = anticipation, preview_size

    def label(self, expert_action: np.ndarray, base_action: np.ndarray | None) -> np.ndarray:
        return expert_action if self.residual is None else self.residual.residual_for(expert_action, base_action)

    def level_ahead(self, x: np.ndarray) -> np.ndarray:
        """``x`` with its terrain preview replaced by the preview's mirror-symmetric part."""
        from wheelleg_env.sensors import mirror_observation

        p = self.preview_size
        x = x.copy()
        x[-p:] = 0.5 * (x + mirror_observation(x, preview_size=p))[-p:]
        return x

    def level_answer(self, i: int, x: np.ndarray) -> np.ndarray:
        """Expert ``i``'s answer to ``x`` with the ground ahead made mirror-symmetric, from its current state."""
        return self.experts[i].counterfactual(self.expert_obs(self.level_ahead(x)))

    @staticmethod
    def anticipating(expert_action: np.ndarray, level: np.ndarray, base_action: np.ndarray) -> np.ndarray:
        """The expert's action with its roll and twist feedback (its answer on level ground ahead, ``level``)
        replaced by the base's (``anticipation``)."""
        from wheelleg_env.sensors import antisymmetric_action

        return np.clip(expert_action - antisymmetric_action(level) + antisymmetric_action(base_action), -1.0, 1.0)

    def counterfactual(self, i: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Expert ``i``'s answer to ``x`` and the label that composes it."""
        a = self.experts[i].counterfactual(self.expert_obs(x))
        b = self.bases[i].counterfactual(self.expert_obs(x)) if self.bases else None
        if self.anticipation:
            a = self.anticipating(a, self.level_answer(i, x), b)
        return a, self.label(a, b)

    def answer(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """The experts' actions on the workers' observations ``obs`` (moving them on a step), the bases' (None
        without a residual action) and the labels."""
        n = len(obs)
        levels = ([self.level_answer(i, obs[i]) for i in range(n)] if self.anticipation
                  else None)  # before predict moves on
        actions = np.stack([e.predict(self.expert_obs(o), deterministic=True)[0] for e, o in zip(self.experts, obs)])
        base_actions = (np.stack([b.predict(self.expert_obs(o), deterministic=True)[0]
                                  for b, o in zip(self.bases, obs)]) if self.bases else None)
        if levels is not None:
            actions = self.anticipating(actions, np.stack(levels), base_actions)
        labels = np.stack([self.label(actions[i], None if base_actions is None else base_actions[i])
                           for i in range(n)])
        return actions, base_actions, labels

    def base_mismatch(self, infos: list[dict], base_actions: np.ndarray | None) -> int:
        """The number of workers whose env composed its action with another base action than the local copy's."""
        if not self.bases:
            return 0
        sent = np.stack([np.asarray(info.get("residual_base_action", np.nan), np.float64).reshape(4)
                         for info in infos])
        return int(np.sum(~(np.abs(sent - base_actions) <= 1e-4).all(axis=1)))

    def reset_done(self, dones: np.ndarray) -> None:
        """Reset the controllers of the workers whose episode ended."""
        for i, d in enumerate(dones):
            if d:
                self.experts[i].reset()
                if self.bases:
                    self.bases[i].reset()


def _local_bases(venv: Any, residual: Any, n: int) -> list:
    """One local copy per worker of the residual action's base controller (none without a residual action)."""
    from wheelleg.learned.residual import ResidualAction

    robot = venv.get_attr("robot")[0] if residual is not None else None
    return [ResidualAction(residual, robot).base for _ in range(n)] if residual is not None else []


def _counterfactual_samples(obs: np.ndarray, prob: float, perturbation: _Perturbation, labeller: _Labeller,
                            rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per worker with probability ``prob``: its observation perturbed, the label and the expert's answer."""
    out = []
    for i in np.flatnonzero(rng.random(len(obs)) < prob):
        x = perturbation.apply(obs[i], perturbation.delta())
        a, y = labeller.counterfactual(i, x)
        out.append((x, y, a))
    return out


def _counterfactual_pair_candidates(obs: np.ndarray, prob: float, scale_min: float, perturbation: _Perturbation,
                                    labeller: _Labeller, rng: np.random.Generator) -> list[tuple]:
    """Per worker with probability ``prob``: ``(worker, perturbed observation, expert's answer, label, scale)``,
    the perturbation scaled log-uniformly in ``[scale_min, 1]``; kept by :func:`_keep_pairs`."""
    pending = []
    for i in np.flatnonzero(rng.random(len(obs)) < prob):
        scale = scale_min ** rng.random()  # log-uniform in [pair_scale_min, 1]
        x = perturbation.apply(obs[i], scale * perturbation.delta())
        pending.append((i, x, *labeller.counterfactual(i, x), scale))
    return pending


def _keep_pairs(pending: list[tuple], obs: np.ndarray, actions: np.ndarray, labels: np.ndarray,
                pairs: tuple[list, list, list, list]) -> None:
    """Append to ``pairs`` the candidates where the expert commands below 0.95 of the limits at both ends."""
    for i, x, a, y, scale in pending:
        if max(np.abs(a).max(), np.abs(actions[i]).max()) <= 0.95:
            for buf, value in zip(pairs, (obs[i].copy(), x, y - labels[i], scale)):
                buf.append(value)


def _executed_action(policy_fn: Any, obs: np.ndarray, labels: np.ndarray, beta: float,
                     rng: np.random.Generator) -> np.ndarray:
    """The step's action: the labels (the expert's) without a policy, else the policy's with each worker's
    replaced by its label with probability ``beta``."""
    if policy_fn is None:
        return labels.copy()
    act = policy_fn(obs)
    use_expert = rng.random(len(obs)) < beta
    act[use_expert] = labels[use_expert]
    return act


def _collected(obs_buf: list, act_buf: list, expert_buf: list, pairs: tuple[list, list, list, list], width: int,
               mismatch: int) -> Collected:
    """The round's buffers as one :class:`Collected`, with the expert's limits and near-limit flags."""
    x0, x1, dy, sc = (np.asarray(b, np.float64).reshape(-1, *shape)
                      for b, shape in zip(pairs, ((width,), (width,), (4,), ())))
    expert_actions = np.concatenate(expert_buf)
    limits = np.where(np.abs(expert_actions) >= 1.0, np.sign(expert_actions), 0.0)
    return Collected(np.concatenate(obs_buf), np.concatenate(act_buf), (x0, x1, dy, sc), limits,
                     np.abs(expert_actions).max(axis=1) > 0.95, mismatch)


def _collect(venv, policy_fn, experts, steps: int, beta: float, rng: np.random.Generator,
             counterfactual_prob: float = 0.0, counterfactual_sd: np.ndarray | None = None,
             counterfactual_held: float = 0.0, pair_prob: float = 0.0, pair_scale_min: float = 0.05,
             residual: Any = None, anticipation: bool = False, preview_size: int = 0) -> Collected:
    """Roll out ``policy_fn`` (None = the expert) in the raw (unnormalised) VecEnv; expert labels every obs.
    With an observation filter (``wheelleg.learned.history``) the expert reads the env's own observation, the first
    ``base_size`` values. With ``counterfactual_prob`` > 0, each worker's step adds, with that probability, one
    sample more: the observation with an :func:`antisymmetric_perturbation` (``counterfactual_sd``), entered as
    if it had just been measured (each filtered copy moves by its filter's share of it), labelled by the
    expert's ``counterfactual`` (the expert's state stays that of the real rollout). A share
    ``counterfactual_held`` of them moves the filtered copies by the whole perturbation instead, as if it had
    lasted.

    With ``pair_prob`` > 0, each worker's step adds, with that probability, one counterfactual pair (lifted and
    held alike, its perturbation scaled by ``s``, log-uniform in ``[pair_scale_min, 1]``) where the expert
    commands below 0.95 of the limits at both ends.

    ``residual`` (a ``wheelleg.learned.residual.ResidualSpec``): the env's action is a residual on a base controller
    (``wheelleg.train.zoo.ResidualOnController``). A local copy of the base per worker reads the same observations as the
    env's, so it answers as the env's will; every label is then the residual that composes the expert's
    action with the base's (``ResidualSpec.residual_for``), a counterfactual's with the base's counterfactual,
    and a step the expert runs sends the residual of its action. The env's ``info["residual_base_action"]``
    checks the copies (:attr:`Collected.base_mismatch_steps`).

    ``anticipation`` (needs ``residual`` and the trailing preview's ``preview_size``): every label composes the
    expert's action with its roll and twist feedback replaced by the base's (``ImitationConfig.anticipation_labels``);
    that composed action is then the "expert's" for the limits and for a step the expert runs."""
    if anticipation and (residual is None or preview_size <= 0):
        raise ValueError("anticipation labels need a residual action (its base's roll feedback replaces the "
                         f"expert's) and a terrain preview; got residual {residual!r}, preview_size {preview_size}")

    filt = getattr(venv, "filter", None)
    # the expert reads the env's own observation (with a preview policy's filters: the first values and the
    # trailing preview); counterfactuals perturb the robot's values and their filtered copies
    base = filt.filtered_size if filt is not None else venv.observation_space.shape[0]
    expert_obs = filt.observation if filt is not None else (lambda x: x)
    perturbation = _Perturbation(filt, base, counterfactual_sd, counterfactual_held, rng)
    obs_buf, act_buf, expert_buf = [], [], []
    pairs: tuple[list, list, list, list] = ([], [], [], [])
    obs = venv.reset()
    n = venv.num_envs
    bases = _local_bases(venv, residual, n)
    for c in (*experts, *bases):
        c.reset()
    labeller = _Labeller(experts, bases, residual, expert_obs, anticipation, preview_size)
    mismatch = 0
    for _ in range(steps // n):
        if counterfactual_prob > 0:
            for x, y, a in _counterfactual_samples(obs, counterfactual_prob, perturbation, labeller, rng):
                obs_buf.append(x[None])
                act_buf.append(y[None])
                expert_buf.append(a[None])
        pending = (_counterfactual_pair_candidates(obs, pair_prob, pair_scale_min, perturbation, labeller, rng)
                   if pair_prob > 0 else [])
        actions, base_actions, labels = labeller.answer(obs)
        _keep_pairs(pending, obs, actions, labels, pairs)
        obs_buf.append(obs.copy())
        act_buf.append(labels)
        expert_buf.append(actions)
        act = _executed_action(policy_fn, obs, labels, beta, rng)
        obs, _, dones, infos = venv.step(act)
        mismatch += labeller.base_mismatch(infos, base_actions)
        labeller.reset_done(dones)
    return _collected(obs_buf, act_buf, expert_buf, pairs, obs.shape[1], mismatch)


def _check_config(cfg: ImitationConfig, residual: Any) -> None:
    """Refuse loss weights, probabilities, scales and final fits out of range, and anticipation labels without
    a residual action (before anything is built)."""
    for label, w in (("saturated_weight", cfg.saturated_weight), ("antisymmetric_weight", cfg.antisymmetric_weight),
                     ("roll_weight", cfg.roll_weight), ("pair_weight", cfg.pair_weight)):
        if w is not None and not (w > 0 and np.isfinite(w)):
            raise ValueError(f"{label} must be a finite number > 0; got {w}")
    for label, p in (("counterfactual_prob", cfg.counterfactual_prob), ("counterfactual_held", cfg.counterfactual_held),
                     ("pair_prob", cfg.pair_prob)):
        if not (0.0 <= p <= 1.0):
            raise ValueError(f"{label} must be in [0, 1]; got {p}")
    if not (0.0 < cfg.pair_scale_min <= 1.0):
        raise ValueError(f"pair_scale_min must be in (0, 1]; got {cfg.pair_scale_min}")
    if not (isinstance(cfg.final_fits, int) and cfg.final_fits >= 1):
        raise ValueError(f"final_fits must be an integer >= 1; got {cfg.final_fits!r}")
    if cfg.anticipation_labels and residual is None:
        raise ValueError("anticipation_labels need a residual action (its base's roll feedback replaces the "
                         "expert's): give --residual base=exact part=antisymmetric ... or a recipe with one")


class _Samples(NamedTuple):
    """Every sample of the rounds so far (float32; ``saturated`` bool): observations, labels, the expert's limits,
    whether it commands near a limit, and the counterfactual pairs (both ends, label change, scale)."""

    obs: np.ndarray
    labels: np.ndarray
    limits: np.ndarray
    saturated: np.ndarray
    pair_x0: np.ndarray
    pair_x1: np.ndarray
    pair_change: np.ndarray
    pair_scale: np.ndarray

    @classmethod
    def empty(cls, width: int) -> _Samples:
        X, Y, L = np.zeros((0, width), np.float32), np.zeros((0, 4), np.float32), np.zeros((0, 4), np.float32)
        S = np.zeros(0, bool)
        P0, P1, PY, PS = (np.zeros((0, *shape), np.float32) for shape in ((width,), (width,), (4,), ()))
        return cls(X, Y, L, S, P0, P1, PY, PS)

    def extended(self, got: Collected, mirror: bool, preview_size: int) -> _Samples:
        """These samples and a round's (``got``), with its left-right mirror images if ``mirror``."""
        from wheelleg_env.sensors import mirror_action, mirror_observation

        def mirror_obs(x: np.ndarray) -> np.ndarray:
            return mirror_observation(x, preview_size=preview_size)

        x, y, (x0, x1, dy, sc), lim, sat = got.obs, got.labels, got.pairs, got.limits, got.saturated
        if mirror:
            x, y = np.concatenate([x, mirror_obs(x)]), np.concatenate([y, mirror_action(y)])
            lim, sat = np.concatenate([lim, mirror_action(lim)]), np.concatenate([sat, sat])
            x0, x1 = np.concatenate([x0, mirror_obs(x0)]), np.concatenate([x1, mirror_obs(x1)])
            dy, sc = np.concatenate([dy, mirror_action(dy)]), np.concatenate([sc, sc])
        X, Y = np.concatenate([self.obs, x.astype(np.float32)]), np.concatenate([self.labels, y.astype(np.float32)])
        L, S = np.concatenate([self.limits, lim.astype(np.float32)]), np.concatenate([self.saturated, sat])
        P0 = np.concatenate([self.pair_x0, x0.astype(np.float32)])
        P1 = np.concatenate([self.pair_x1, x1.astype(np.float32)])
        PY = np.concatenate([self.pair_change, dy.astype(np.float32)])
        PS = np.concatenate([self.pair_scale, sc.astype(np.float32)])
        return _Samples(X, Y, L, S, P0, P1, PY, PS)


def _fit_normalisation(venv_norm: Any, X: np.ndarray, symmetric: bool, preview_size: int) -> None:
    """Set ``venv_norm.obs_rms`` to the mean and variance of the observations ``X`` (made mirror-symmetric if
    ``symmetric``)."""
    from wheelleg.train.symmetric import symmetrise_rms

    venv_norm.obs_rms.mean = X.mean(axis=0).astype(np.float64)
    venv_norm.obs_rms.var = X.var(axis=0).astype(np.float64) + 1e-8
    venv_norm.obs_rms.count = float(len(X))
    if symmetric:
        symmetrise_rms(venv_norm.obs_rms, preview_size=preview_size)


class _FitData(NamedTuple):
    """The samples as the fits read them (torch): normalised observations, labels, limits, per-sample loss
    weights, and the pairs' normalised ends, label changes and scales."""

    obs: Any
    labels: Any
    limits: Any
    weights: Any
    pair_x0: Any
    pair_x1: Any
    pair_change: Any
    pair_scale: Any


def _fit_data(venv_norm: Any, samples: _Samples, saturated_weight: float) -> _FitData:
    """:class:`_FitData` of ``samples``, normalised by ``venv_norm``; the saturated samples weigh
    ``saturated_weight``."""
    import torch as th

    Xn = th.as_tensor(venv_norm.normalize_obs(samples.obs), dtype=th.float32)
    Yt, Lt = th.as_tensor(samples.labels), th.as_tensor(samples.limits)
    P0n, P1n = (th.as_tensor(venv_norm.normalize_obs(p), dtype=th.float32) for p in (samples.pair_x0, samples.pair_x1))
    PYt, PSt = th.as_tensor(samples.pair_change), th.as_tensor(samples.pair_scale)
    weights = th.where(th.as_tensor(samples.saturated), float(saturated_weight), 1.0)
    return _FitData(Xn, Yt, Lt, weights, P0n, P1n, PYt, PSt)


def _action_mean(policy: Any, x: Any) -> Any:
    """The policy's deterministic action (torch) for a batch of normalised observations."""
    return policy.get_distribution(x).distribution.mean


def _fit(policy: Any, optimiser: Any, data: _FitData, cfg: ImitationConfig, n_steps: int, final: bool,
         gen: Any) -> None:
    """``n_steps`` Adam steps on minibatches drawn by ``gen`` (``final``: the learning rate decayed)."""
    import torch as th

    pair_batch = max(1, cfg.batch_size // 4)
    for k in range(n_steps):
        if final:  # cosine decay to 1% of the learning rate over the last refit
            lr = cfg.learning_rate * (0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * k / n_steps)))
            for group in optimiser.param_groups:
                group["lr"] = lr
        idx = th.randint(len(data.obs), (cfg.batch_size,), generator=gen)
        mean = _action_mean(policy, data.obs[idx])
        err2 = imitation_squared_error(mean, data.labels[idx], cfg.bound_loss, cfg.antisymmetric_weight,
                                       cfg.roll_weight, data.limits[idx])
        loss = th.mean(data.weights[idx, None] * err2)
        if len(data.pair_x0):
            pidx = th.randint(len(data.pair_x0), (pair_batch,), generator=gen)
            loss = loss + cfg.pair_weight * th.mean(pair_squared_error(
                _action_mean(policy, data.pair_x0[pidx]), _action_mean(policy, data.pair_x1[pidx]),
                data.pair_change[pidx], data.pair_scale[pidx]))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()


def _scores(policy: Any, data: _FitData) -> dict:
    """The fit's action mse on every sample (outputs clipped to the limits), and the pairs' derivative mse."""
    import torch as th

    with th.no_grad():
        out = {"mse": th.mean((th.clamp(_action_mean(policy, data.obs), -1, 1) - data.labels) ** 2).item()}
        if len(data.pair_x0):
            out["pairs"] = int(len(data.pair_x0))
            out["pair_mse"] = th.mean(pair_squared_error(_action_mean(policy, data.pair_x0),
                                                         _action_mean(policy, data.pair_x1),
                                                         data.pair_change, data.pair_scale)).item()
    return out


def _refit(policy: Any, optimiser: Any, data: _FitData, cfg: ImitationConfig, rnd: int, seed: int, log: Any,
           on_candidate: Callable[[int], None] | None) -> list[dict]:
    """Round ``rnd``'s refit of the policy, or in the last round its ``final_fits`` refits from the same start
    (each a candidate, ``on_candidate``; the policy ends as refit 0); the scores of each."""
    import copy

    import torch as th

    final = rnd == cfg.rounds
    n_steps = cfg.final_fit_steps if final else cfg.fit_steps
    n_fits = cfg.final_fits if final else 1
    start = (copy.deepcopy(policy.state_dict()), copy.deepcopy(optimiser.state_dict())) if n_fits > 1 else None
    fits, kept = [], None
    for j in range(n_fits):
        if j > 0:
            policy.load_state_dict(start[0])
            optimiser.load_state_dict(start[1])
        _fit(policy, optimiser, data, cfg, n_steps, final,
             th.Generator().manual_seed(seed * 1000 + rnd + 7919 * j))  # j = 0: a single fit's order
        fits.append({"fit": j, **_scores(policy, data)})
        if n_fits > 1:
            log(f"imitation final fit {j}: action mse {fits[-1]['mse']:.5f}")
            if on_candidate is not None:
                on_candidate(j)
            if j == 0:
                kept = copy.deepcopy(policy.state_dict())
    if kept is not None:
        policy.load_state_dict(kept)
    return fits


def _round_entry(rnd: int, n_samples: int, fits: list[dict]) -> dict:
    """The record of a round: its sample count and refit 0's scores (with several final fits, every one's)."""
    entry = {"round": rnd, "samples": int(n_samples), **fits[0]}
    del entry["fit"]
    if len(fits) > 1:
        entry["final_fits"] = fits
    return entry


def _record(cfg: ImitationConfig, sd_by_field: dict[str, float], residual: Any, mismatch: int, n_envs: int,
            history: list[dict]) -> dict:
    """What :func:`pretrain` returns: the settings, the env steps and the rounds' records."""
    return {"expert": cfg.expert, "expert_params": cfg.expert_params or {}, "mirror": cfg.mirror,
            "saturated_weight": cfg.saturated_weight, "bound_loss": cfg.bound_loss,
            "antisymmetric_weight": cfg.antisymmetric_weight, "roll_weight": cfg.roll_weight,
            "counterfactual_prob": cfg.counterfactual_prob, "counterfactual_held": cfg.counterfactual_held,
            "counterfactual_sd": sd_by_field if cfg.counterfactual_prob > 0 or cfg.pair_prob > 0 else None,
            "pair_prob": cfg.pair_prob, "pair_weight": cfg.pair_weight, "pair_scale_min": cfg.pair_scale_min,
            "final_fits": cfg.final_fits, "anticipation_labels": cfg.anticipation_labels,
            "residual": None if residual is None else residual.to_dict(), "base_mismatch_steps": mismatch,
            "env_steps": (cfg.rounds + 1) * (cfg.steps_per_round // n_envs) * n_envs,
            "rounds": history}


def pretrain(model: Any, venv_norm: Any, cfg: ImitationConfig, seed: int = 0, log: Any = print,
             on_candidate: Callable[[int], None] | None = None, residual: Any = None) -> dict:
    """Fit ``model.policy`` (an SB3 ActorCritic policy) to the expert by DAgger; updates ``venv_norm.obs_rms``.

    ``venv_norm`` is the VecNormalize around the training VecEnv; rollouts use its raw ``venv`` underneath,
    and the learnt normalisation is the mean and variance of every observation collected. With
    ``cfg.final_fits`` > 1, ``on_candidate(j)`` is called after final refit ``j`` with ``model.policy`` in that
    state (to save it); the policy ends in the state of refit 0. ``residual`` (a
    ``wheelleg.learned.residual.ResidualSpec``, that of the env's ``wheelleg.train.zoo.ResidualOnController``): the policy
    learns the residual that composes the expert's action on that base (:func:`_collect`).
    """
    import torch as th

    from wheelleg.baselines import make_controller
    from wheelleg.train.symmetric import MirrorActorCriticPolicy

    _check_config(cfg, residual)
    sd_by_field = effective_counterfactual_sd(cfg.counterfactual_sd)
    sd = counterfactual_sd_vector(sd_by_field)
    raw = venv_norm.venv
    robot = raw.get_attr("robot")[0]
    experts = [make_controller(cfg.expert, robot, **(cfg.expert_params or {})) for _ in range(raw.num_envs)]
    rng = np.random.default_rng(seed)
    policy = model.policy
    symmetric = cfg.mirror or isinstance(policy, MirrorActorCriticPolicy)
    filt = getattr(raw, "filter", None)
    preview_size = filt.spec.preview_size if filt is not None else 0
    optimiser = th.optim.Adam(policy.parameters(), lr=cfg.learning_rate)
    samples = _Samples.empty(raw.observation_space.shape[0])
    mismatch = 0
    history = []

    def policy_fn(obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            o = th.as_tensor(venv_norm.normalize_obs(obs), dtype=th.float32)
            return np.clip(_action_mean(policy, o).numpy(), -1, 1)

    for rnd in range(cfg.rounds + 1):
        got = _collect(raw, None if rnd == 0 else policy_fn, experts, cfg.steps_per_round, cfg.beta, rng,
                       cfg.counterfactual_prob, sd, cfg.counterfactual_held, cfg.pair_prob, cfg.pair_scale_min,
                       residual, cfg.anticipation_labels, preview_size)
        mismatch += got.base_mismatch_steps
        if got.base_mismatch_steps:
            log(f"imitation round {rnd}: the local {residual.base} differed from the env's on "
                f"{got.base_mismatch_steps} steps (their labels compose another base action)")
        samples = samples.extended(got, cfg.mirror, preview_size)
        _fit_normalisation(venv_norm, samples.obs, symmetric, preview_size)
        data = _fit_data(venv_norm, samples, cfg.saturated_weight)
        policy.train()
        entry = _round_entry(rnd, len(samples.obs), _refit(policy, optimiser, data, cfg, rnd, seed, log, on_candidate))
        history.append(entry)
        log(f"imitation round {rnd}: {len(samples.obs)} samples, action mse {entry['mse']:.5f}"
            + (f", {entry['pairs']} pairs, derivative mse {entry['pair_mse']:.5f}" if len(data.pair_x0) else ""))
    return _record(cfg, sd_by_field, residual, mismatch, raw.num_envs, history)
