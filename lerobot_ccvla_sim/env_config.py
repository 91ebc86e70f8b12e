"""``--env.type=ccvla_sim``: lerobot ``EnvConfig`` of the CC-VLA sim tasks (``--env.task=wb_base`` ...)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_ccvla import schema

GYM_NAMESPACE = "lerobot_ccvla_sim"
TASK_IDS = ("pb_base", "pb_ood", "pi_base", "pi_pro", "ow_base", "wb_base", "wb_ood")


@EnvConfig.register_subclass("ccvla_sim")
@dataclass
class CCVLASimEnvConfig(EnvConfig):
    """A CC-VLA MuJoCo task: UR5e + F/T + VG-ACC at 500 Hz, observations per the dataset schema."""

    task: str | None = "wb_base"  # task condition: pb_base, pb_ood, pi_base, pi_pro, ow_base, wb_base, wb_ood
    fps: int = schema.DEFAULT_FPS  # policy rate (Hz): one env step executes one action for 1/fps s
    episode_length: int | None = None  # max policy steps per episode (None: the task's default)
    image_size: int = 96  # square camera resolution (pixels) of observation.images.{front,wrist}
    history_len: int = schema.DEFAULT_HISTORY_LEN  # wrench-history entries in observation.state
    controller_mode: str = "variable"  # VG-ACC mode: variable, fixed_low, fixed_high, position
    ft_noise_std: float = 0.0  # Gaussian F/T sensor noise (N; torques get a tenth, N·m)
    metrics_path: str | None = (
        None  # JSONL file for per-episode metrics (None: $CCVLA_METRICS_DIR or outputs/)
    )
    render_mode: str = "rgb_array"  # for lerobot-eval's videos
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from lerobot_ccvla_sim.tasks import canonical_task_id

        self.task = canonical_task_id(self.task or "wb_base")
        if self.image_size < 16:
            raise ValueError(f"image_size must be >= 16 pixels, got {self.image_size}")
        if self.controller_mode not in ("variable", "fixed_low", "fixed_high", "position"):
            raise ValueError(
                "controller_mode must be variable, fixed_low, fixed_high or position; "
                f"got {self.controller_mode!r}"
            )
        n_state = len(schema.state_names(self.history_len))
        img = (self.image_size, self.image_size, 3)
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(schema.ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(n_state,)),
            **{
                f"pixels/{cam}": PolicyFeature(type=FeatureType.VISUAL, shape=img)
                for cam in schema.CAMERA_NAMES
            },
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            **{f"pixels/{cam}": f"{OBS_IMAGES}.{cam}" for cam in schema.CAMERA_NAMES},
        }

    @property
    def package_name(self) -> str:
        return GYM_NAMESPACE

    @property
    def gym_kwargs(self) -> dict:
        kwargs = {
            "image_size": self.image_size,
            "fps": self.fps,
            "history_len": self.history_len,
            "controller_mode": self.controller_mode,
            "ft_noise_std": self.ft_noise_std,
            "metrics_path": self.metrics_path,
            "render_mode": self.render_mode,
        }
        if self.episode_length is not None:
            kwargs["max_episode_steps"] = self.episode_length
        return kwargs
