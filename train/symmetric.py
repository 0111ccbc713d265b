"""Left-right symmetric policies (PPO's actor-critic; SAC's, TD3's and TQC's actors): exactly mirror-equivariant.

The robot is symmetric about its x-z plane (``wheelleg_env.geometry.MIRROR_LEGS``), and so is every scripted
baseline: on the mirror image of a state they command the mirror image of their action. An MLP trained on
mirrored samples is only nearly so, and on a course that is level across (the paper's) a small asymmetry of
its output rolls the body by a few tenths of a degree where the baselines hold it to hundredths. This policy
removes the asymmetry by construction (symmetrisation, as in symmetric locomotion policies):

    mean(s) = (mu(s) + M_a mu(M_s s)) / 2,   value(s) = (v(s) + v(M_s s)) / 2,   log_std = (l + M_a l) / 2

where ``mu``, ``v`` are SB3's usual MLP heads, ``M_s`` the observation mirror (a signed permutation,
``wheelleg_env.sensors.mirror_map``) and ``M_a`` the action mirror (a leg permutation). Then
``mean(M_s s) = M_a mean(s)`` holds to the last bit (float addition commutes), and on a mirror-symmetric
state the action is itself symmetric. The mirror acts on the *normalised* observation, which is the mirror
of the raw one when the VecNormalize statistics are themselves mirror-symmetric: :func:`symmetrise_rms`
makes them so (``wheelleg.train.imitation`` calls it). Costs one more forward pass (a batch twice as long).

Use it as ``policy: MirrorMlpPolicy`` in ``train/hyperparams/ppo.yml`` (or ``--hyperparams
policy=MirrorMlpPolicy``); it saves, loads and exports (``wheelleg export``) like ``MlpPolicy``.

SAC, TD3 and TQC get the same symmetrisation of their actors (``MirrorSACPolicy``, ``MirrorTD3Policy``,
``MirrorTQCPolicy``; ``MirrorMlpPolicy`` resolves to the run's algorithm's): the actor's mean (and log-std, for the
squashed Gaussians) is ``(f(s) + M_a f(M_s s)) / 2``, and tanh, elementwise, keeps the equivariance. Their critics
are left as they are: a mirror-equivariant actor is what holds a symmetric state's action symmetric.

``policy_kwargs=dict(ignore_fields=("cylinder_speed", ...))`` hides whole observation fields (and their filtered
copies) from the networks: their normalised values enter as 0, the mean. An imitation student should not see
what its expert does not read: the measured cylinder speeds are mostly the expert's previous command, and a
student that reads them learns to copy its own last action (the "copycat" problem of behaviour cloning from
histories: Wen et al., 2020), which in closed loop feeds its own twist and roll back. The mask is
mirror-invariant (whole fields), so the symmetry stays exact.

``policy_kwargs=dict(antisymmetric_input="preview")`` (or ``"symmetric-state"``) restricts what the action's
left-right *antisymmetric* part (``(a - M_a a) / 2``: the roll and twist commands) may read, for a preview policy:

    mean(s) = P_s m(s) + P_a m(r(s)),   P_s a = (a + M_a a) / 2,   P_a a = (a - M_a a) / 2

with ``m`` the symmetrised mean above and ``r(s)`` the input with the robot's values (the observation and its
filtered copies) zeroed (``"preview"``: the normalised mean) or replaced by their mirror-symmetric part
``(x + M_s x) / 2`` (``"symmetric-state"``), the terrain preview kept. ``r`` commutes with the mirror, so
``mean`` stays exactly equivariant; and where the preview is itself mirror-symmetric (a course level across),
``r(s)`` is a fixed point of the mirror, so the antisymmetric command is exactly zero whatever the robot's own
asymmetries: the policy cannot amplify them into roll. Its roll feedback must then come from elsewhere: a residual
on the antisymmetric part of ``exact`` (``wheelleg.learned.residual``, ``part="antisymmetric"``), whose roll and twist
the policy corrects only from the terrain ahead. The actor runs twice more (a batch four times as long).
Tried once (``train/recipes/ppo-dagger-mpc-antisym-preview.yml``; the preview policy's model card, eighteenth run):
the paper course's roll fell to 0.014 deg, but a roll command read from the terrain alone fires wherever the
ground is rough across, and the unseen hills rolled on every seed.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy

from wheelleg_env.geometry import MIRROR_LEGS
from wheelleg_env.sensors import OBS_LAYOUT, mirror_map, observation_block


class MirrorActorCriticPolicy(ActorCriticPolicy):
    """SB3's ``ActorCriticPolicy`` (MLP, shared flatten extractor, Gaussian actions) symmetrised left-right."""

    def __init__(self, observation_space: Any, action_space: Any, *args: Any, ignore_fields: tuple[str, ...] = (),
                 preview_size: int = 0, antisymmetric_input: str = "all", **kwargs: Any):
        super().__init__(observation_space, action_space, *args, **kwargs)
        self.ignore_fields = tuple(ignore_fields)
        #: values of the terrain preview that end the input (a preview policy's, ``wheelleg.learned.history``); 0 = none
        self.preview_size = int(preview_size)
        #: what the action's antisymmetric part reads (see the module): "all", "preview", "symmetric-state"
        self.antisymmetric_input = antisymmetric_input
        if antisymmetric_input not in ANTISYMMETRIC_INPUTS:
            raise ValueError(f"antisymmetric_input must be one of {list(ANTISYMMETRIC_INPUTS)}; got "
                             f"{antisymmetric_input!r}")
        if antisymmetric_input != "all" and self.preview_size <= 0:
            raise ValueError(f"antisymmetric_input={antisymmetric_input!r} leaves the roll and twist commands only "
                             f"the terrain preview to read, and this policy's input has none (preview_size 0): "
                             f"give the env terrain_preview=True, or antisymmetric_input='all'")
        unknown = [f for f in self.ignore_fields if f not in OBS_LAYOUT.slices]
        if unknown or isinstance(ignore_fields, str):
            raise ValueError(f"ignore_fields must be a tuple of observation fields; got {ignore_fields!r} "
                             f"(unknown: {unknown}); fields: {list(OBS_LAYOUT.slices)}")
        if not self.share_features_extractor:
            raise ValueError("MirrorActorCriticPolicy needs share_features_extractor=True (the default)")
        if not isinstance(self.action_dist, DiagGaussianDistribution):
            raise ValueError("MirrorActorCriticPolicy needs a Box action space with a diagonal Gaussian "
                             f"(use_sde=False); got {type(self.action_dist).__name__}")
        _check_mirror_spaces(type(self).__name__, observation_space, action_space, self.features_extractor,
                             self.features_dim)
        _register_mirror(self, observation_space.shape[0], self.preview_size)
        self.register_buffer("input_mask", th.as_tensor(input_mask(observation_space.shape[0], self.ignore_fields,
                                                                   self.preview_size),
                                                        dtype=th.float32), persistent=False)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "ignore_fields": self.ignore_fields,
                "preview_size": self.preview_size, "antisymmetric_input": self.antisymmetric_input}

    def mirror_obs(self, obs: th.Tensor) -> th.Tensor:
        return obs[..., self.obs_index] * self.obs_sign

    def mirror_act(self, act: th.Tensor) -> th.Tensor:
        return act[..., self.act_index]

    def _heads(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Symmetrised (action mean, value) for a batch of normalised observations."""
        features = self.extract_features(obs)
        if self.ignore_fields:
            features = features * self.input_mask
        n = features.shape[0]
        mirrored = self.mirror_obs(features)
        latent_pi, latent_vf = self.mlp_extractor(th.cat([features, mirrored]))
        mean = _symmetrise(self.action_net(latent_pi), n, self.act_index)
        values = self.value_net(latent_vf)
        if self.antisymmetric_input != "all":
            reduced = self._antisymmetric_input(features, mirrored)
            anti = self.action_net(self.mlp_extractor.forward_actor(th.cat([reduced, self.mirror_obs(reduced)])))
            anti = _symmetrise(anti, n, self.act_index)
            mean = 0.5 * (mean + self.mirror_act(mean)) + 0.5 * (anti - self.mirror_act(anti))
        return mean, 0.5 * (values[:n] + values[n:])

    def _antisymmetric_input(self, features: th.Tensor, mirrored: th.Tensor) -> th.Tensor:
        """``r(s)`` of the module from the features and their mirror image: the robot's values zeroed or made
        mirror-symmetric, the trailing preview kept."""
        body, preview = features[..., :-self.preview_size], features[..., -self.preview_size:]
        if self.antisymmetric_input == "preview":
            body = th.zeros_like(body)
        else:
            body = 0.5 * (body + mirrored[..., :-self.preview_size])
        return th.cat([body, preview], dim=-1)

    def _distribution(self, mean: th.Tensor) -> DiagGaussianDistribution:
        log_std = 0.5 * (self.log_std + self.mirror_act(self.log_std))
        return self.action_dist.proba_distribution(mean, log_std)

    def forward(self, obs: th.Tensor, deterministic: bool = False):
        mean, values = self._heads(obs)
        distribution = self._distribution(mean)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        return actions.reshape((-1, *self.action_space.shape)), values, log_prob

    def evaluate_actions(self, obs: th.Tensor, actions: th.Tensor):
        mean, values = self._heads(obs)
        distribution = self._distribution(mean)
        return values, distribution.log_prob(actions), distribution.entropy()

    def get_distribution(self, obs: th.Tensor) -> DiagGaussianDistribution:
        return self._distribution(self._heads(obs)[0])

    def predict_values(self, obs: th.Tensor) -> th.Tensor:
        return self._heads(obs)[1]


def _symmetrise(out: th.Tensor, n: int, act_index: th.Tensor) -> th.Tensor:
    """``(f(s) + M_a f(M_s s)) / 2`` from one batch ``out`` of ``2 n`` actions: ``f`` of ``n`` inputs, then of their
    mirror images (the actor's output of ``cat([s, M_s s])``)."""
    return 0.5 * (out[:n] + out[n:][..., act_index])


#: What the action's antisymmetric part of a :class:`MirrorActorCriticPolicy` may read (see the module).
ANTISYMMETRIC_INPUTS: tuple[str, ...] = ("all", "preview", "symmetric-state")


def input_mask(size: int, fields: tuple[str, ...], preview_size: int = 0) -> np.ndarray:
    """1 per policy input of ``size`` values, 0 for the observation ``fields`` in the observation and in each
    filtered copy of it (``wheelleg_env.sensors.observation_block``; ``preview_size``: a trailing terrain preview,
    kept)."""
    body = size - preview_size
    base = OBS_LAYOUT.size if preview_size else observation_block(size)
    mask = np.ones(size)
    for name in fields:
        sl = OBS_LAYOUT.slices[name]
        for start in range(0, body, base):
            mask[start + sl.start: start + sl.stop] = 0.0
    return mask


# --------------------------------------------------------------------------------------------------
# the off-policy actors (SAC, TD3, TQC): the same symmetrisation of the actor; the critics stay as they are
# --------------------------------------------------------------------------------------------------
def _check_mirror_spaces(cls: str, observation_space: Any, action_space: Any, extractor: Any,
                         features_dim: int) -> None:
    """A mirrored policy or actor needs flat observations, 4 cylinder actions and the flatten extractor."""
    if observation_space.shape is None or len(observation_space.shape) != 1 or action_space.shape != (4,):
        raise ValueError(f"{cls} needs (n,) observations and 4 cylinder actions; got "
                         f"{observation_space.shape} -> {action_space.shape}")
    if features_dim != observation_space.shape[0]:
        raise ValueError(f"{cls} needs the flatten features extractor; got {type(extractor).__name__} with "
                         f"{features_dim} features for {observation_space.shape[0]} observations")


def _register_mirror(module: th.nn.Module, n_obs: int, preview_size: int) -> None:
    """The mirror's buffers on ``module``: ``obs_index`` and ``obs_sign`` (the observation's signed permutation,
    :func:`~wheelleg_env.sensors.mirror_map`) and ``act_index`` (the legs' permutation)."""
    index, sign = mirror_map(n_obs, preview_size=preview_size)
    module.register_buffer("obs_index", th.as_tensor(index, dtype=th.long), persistent=False)
    module.register_buffer("obs_sign", th.as_tensor(sign, dtype=th.float32), persistent=False)
    module.register_buffer("act_index", th.as_tensor(MIRROR_LEGS, dtype=th.long), persistent=False)


def _mirror_actor(base: type) -> type:
    """``base`` (an SB3 actor) symmetrised: the action mean (SAC, TQC: and its log-std; TD3: the action) is
    ``(f(s) + M_a f(M_s s)) / 2`` as in :class:`MirrorActorCriticPolicy`. The critics need no change: a
    mirror-equivariant actor is what makes the action on a symmetric state symmetric."""

    algo = base.__module__.split(".")[-2]  # stable_baselines3.sac.policies -> sac

    class MirrorActor(base):  # type: ignore[misc, valid-type]
        def __init__(self, observation_space: Any, action_space: Any, *args: Any, preview_size: int = 0,
                     **kwargs: Any):
            super().__init__(observation_space, action_space, *args, **kwargs)
            if getattr(self, "use_sde", False):
                raise ValueError(f"the mirrored {algo} actor needs use_sde=False")
            _check_mirror_spaces(type(self).__name__, observation_space, action_space, self.features_extractor,
                                 self.features_dim)
            self.preview_size = int(preview_size)
            _register_mirror(self, observation_space.shape[0], self.preview_size)

        def _get_constructor_parameters(self) -> dict[str, Any]:
            return {**super()._get_constructor_parameters(), "preview_size": self.preview_size}

        def _both(self, obs: th.Tensor) -> th.Tensor:
            return th.cat([obs, obs[..., self.obs_index] * self.obs_sign])

        def _sym(self, x: th.Tensor, n: int) -> th.Tensor:
            return _symmetrise(x, n, self.act_index)

        if hasattr(base, "get_action_dist_params"):  # SAC, TQC: a squashed Gaussian, elementwise
            def get_action_dist_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
                n = obs.shape[0]
                mean, log_std, _ = super().get_action_dist_params(self._both(obs))
                return self._sym(mean, n), self._sym(log_std, n), {}
        else:  # TD3: a deterministic tanh actor
            def forward(self, obs: th.Tensor) -> th.Tensor:
                return self._sym(super().forward(self._both(obs)), obs.shape[0])

    MirrorActor.__name__ = MirrorActor.__qualname__ = f"Mirror{algo.upper()}Actor"
    return MirrorActor


def _mirror_off_policy(policy_base: type, actor_base: type, name: str) -> type:
    """``policy_base`` (SB3's SACPolicy, TD3Policy or TQCPolicy) with the mirrored actor; ``preview_size`` as for
    :class:`MirrorActorCriticPolicy` (the trailing terrain preview the mirror permutes by wheel)."""
    actor_cls = _mirror_actor(actor_base)

    def __init__(self: Any, *args: Any, preview_size: int = 0, **kwargs: Any) -> None:
        self.preview_size = int(preview_size)  # read by make_actor, which the base's __init__ calls
        policy_base.__init__(self, *args, **kwargs)

    def make_actor(self: Any, features_extractor: Any = None) -> Any:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return actor_cls(**actor_kwargs, preview_size=self.preview_size).to(self.device)

    def _get_constructor_parameters(self: Any) -> dict[str, Any]:
        return {**policy_base._get_constructor_parameters(self), "preview_size": self.preview_size}

    doc = f"SB3's ``{policy_base.__name__}`` with its actor symmetrised left-right (``{actor_cls.__name__}``)."
    return type(name, (policy_base,), {"__init__": __init__, "make_actor": make_actor, "__doc__": doc,
                                       "_get_constructor_parameters": _get_constructor_parameters,
                                       "__module__": __name__})


def _off_policy_classes() -> dict[str, type]:
    from sb3_contrib.tqc.policies import Actor as TQCActor
    from sb3_contrib.tqc.policies import TQCPolicy
    from stable_baselines3.sac.policies import Actor as SACActor
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import Actor as TD3Actor
    from stable_baselines3.td3.policies import TD3Policy

    return {"sac": _mirror_off_policy(SACPolicy, SACActor, "MirrorSACPolicy"),
            "td3": _mirror_off_policy(TD3Policy, TD3Actor, "MirrorTD3Policy"),
            "tqc": _mirror_off_policy(TQCPolicy, TQCActor, "MirrorTQCPolicy")}


_OFF = _off_policy_classes()
MirrorSACPolicy, MirrorTD3Policy, MirrorTQCPolicy = _OFF["sac"], _OFF["td3"], _OFF["tqc"]

#: The left-right symmetric policy of each algorithm: ``policy: MirrorMlpPolicy`` (or ``--hyperparams
#: policy=MirrorMlpPolicy``) resolves to the one of the run's algorithm.
MIRROR_POLICIES: dict[str, type] = {"ppo": MirrorActorCriticPolicy, **_OFF}
#: Policy names the YAML / ``--hyperparams policy=...`` may use beyond SB3's own aliases.
POLICY_CLASSES = {"MirrorMlpPolicy": MIRROR_POLICIES}
#: The same policies by the dotted class path rl-baselines3-zoo imports (``policy:`` in the YAML), to their algorithm.
DOTTED_POLICY_CLASSES = {f"{__name__}.{cls.__name__}": algo for algo, cls in MIRROR_POLICIES.items()}


def symmetrise_rms(rms: Any, size: int | None = None, preview_size: int = 0) -> None:
    """Make a RunningMeanStd (``obs_rms`` of a VecNormalize) mirror-symmetric in place, bit-exactly.

    The result is the mean and variance of the data together with its mirror image, so that normalising
    commutes with the mirror: ``normalize(mirror(o)) == mirror(normalize(o))`` exactly. ``preview_size``: the
    trailing terrain preview of a preview policy's input (``wheelleg_env.sensors.mirror_map``).
    """
    mean, var = np.asarray(rms.mean, dtype=np.float64), np.asarray(rms.var, dtype=np.float64)
    index, sign, second = _rms_mirror(mean.shape[-1] if size is None else size, int(preview_size))
    m_mean = sign * mean[index]
    sym_mean = 0.5 * (mean + m_mean)
    # variance of the union: mean of the two variances plus the spread of the two means
    sym_var = 0.5 * (var + var[index]) + (0.5 * (mean - m_mean)) ** 2
    # write each mirror pair from one computed value so the symmetry is exact to the bit
    sym_mean[second] = sign[second] * sym_mean[index[second]]
    sym_var[second] = sym_var[index[second]]
    rms.mean, rms.var = sym_mean, sym_var


@lru_cache(maxsize=8)
def _rms_mirror(size: int, preview_size: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``mirror_map(size)`` and the mask of the second value of each mirror pair, built once per size:
    :func:`symmetrise_rms` runs at every training step (``wheelleg.train.zoo.SymmetriseObsRms``), and building the map
    cost more than the rest of it (``wheelleg rl-speed``). Read-only arrays, since they are shared."""
    index, sign = mirror_map(size, preview_size=preview_size)
    second = index < np.arange(index.size)
    for a in (index, sign, second):
        a.setflags(write=False)
    return index, sign, second
