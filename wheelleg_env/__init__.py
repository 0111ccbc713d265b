"""wheelleg: simulation benchmark and deployment kit for posture control of wheel-legged robots on hills.

Importing this package registers ``WheelLeg-Course-v0`` and ``WheelLeg-InSitu-v0`` with Gymnasium, and on a
machine without a display chooses MuJoCo's headless OpenGL back-end (:mod:`wheelleg_env.headless`).
"""

from wheelleg_env.headless import choose_gl_backend

choose_gl_backend()  # before anything imports mujoco

from gymnasium.envs.registration import register, registry  # noqa: E402

__version__ = "0.1.0"

for _id, _entry in (
    ("WheelLeg-Course-v0", "wheelleg_env.envs.course_v0:WheelLegCourseEnv"),
    ("WheelLeg-InSitu-v0", "wheelleg_env.envs.insitu_v0:WheelLegInSituEnv"),
):
    if _id not in registry:
        register(id=_id, entry_point=_entry, max_episode_steps=None)

ENV_IDS = ("WheelLeg-Course-v0", "WheelLeg-InSitu-v0")
