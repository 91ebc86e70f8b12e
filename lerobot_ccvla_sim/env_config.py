"""``--env.type=ccvla_sim``: lerobot ``EnvConfig`` of the CC-VLA sim tasks (``--env.task=wb_base`` ...)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_ccvla import schema
from lerobot_ccvla.control.vgacc import CONTROLLER_MODES
from lerobot_ccvla.control.vgacc_config import VGACCConfig, vgacc_config_with

GYM_NAMESPACE = "lerobot_ccvla_sim"


def check_policy_rates(policy_path: str | None, env_contract: dict, tcp_history: bool | None = None) -> None:
    """Raise ``ValueError`` when the ccvla checkpoint at ``policy_path`` (a local folder with config.json) was
    trained at another fps, history length or history period than ``env_contract``, or (``tcp_history`` not
    None) on states with or without the TCP history when the env's are the other way; other policies, Hub ids
    and rates the dataset did not record are not checked."""
    if not policy_path:
        return
    cfg_file = Path(policy_path) / "config.json"
    if not cfg_file.is_file():
        return
    cfg = json.loads(cfg_file.read_text())
    if cfg.get("type") != "ccvla":
        return
    trained = {"fps": cfg.get("dataset_fps"), "history_len": cfg.get("history_len"),
               "history_period_s": cfg.get("history_period_s")}  # fmt: skip
    names = cfg.get("state_feature_names")
    if tcp_history is not None and names and schema.has_tcp_history(names) != tcp_history:
        trained_tcp = schema.has_tcp_history(names)
        raise ValueError(
            f"the policy at {policy_path} was trained on states {'with' if trained_tcp else 'without'} the "
            f"TCP history (tcp_history.*) but the env's have {'it' if tcp_history else 'none'}; evaluate "
            f"with --env.tcp_history={str(trained_tcp).lower()}"
        )
    bad = schema.contract_mismatch(trained, env_contract)
    if bad:
        flags = " ".join(f"--env.{k}={trained[k]}" for k in bad)
        raise ValueError(
            f"the policy at {policy_path} was trained at "
            + ", ".join(f"{k}={trained[k]}" for k in bad)
            + " but the env runs "
            + ", ".join(f"{k}={env_contract[k]}" for k in bad)
            + f"; evaluate with {flags}"
        )


@EnvConfig.register_subclass("ccvla_sim")
@dataclass
class CCVLASimEnvConfig(EnvConfig):
    """A CC-VLA MuJoCo task: UR5e + F/T + VG-ACC at 500 Hz, observations per the dataset schema."""

    task: str | None = "wb_base"  # task condition: pb_base, pb_ood, pi_base, pi_pro, ow_base, wb_base, wb_ood
    fps: int = schema.DEFAULT_FPS  # policy rate (Hz): one env step executes one action for 1/fps s
    episode_length: int | None = None  # max policy steps per episode (None: the task's default)
    image_size: int = 96  # square camera resolution (pixels) of observation.images.{front,wrist}
    history_len: int = schema.DEFAULT_HISTORY_LEN  # wrench-history entries in observation.state
    history_period_s: float = schema.DEFAULT_HISTORY_PERIOD_S  # length of one wrench-history block mean (s)
    tcp_history: bool = False  # add tcp_history.{k}.{x,y,z} (TCP position at each block's end) to the state
    controller_mode: str = "variable"  # VG-ACC mode: variable, fixed_low, fixed_high, position
    ft_noise_std: float = 0.0  # Gaussian F/T sensor noise (N; torques get a tenth, N·m)
    # VG-ACC breakthrough guard: hold the reference when a pushed contact's |F| falls this much (N) within
    # 50 ms while moving into it, until the next action (None: off)
    breakthrough_drop_n: float | None = None
    # VG-ACC seek: a demanded force not yet felt moves the reference toward the contact at this speed (m/s)
    # up to 8 cm past K⁻¹F_d, as a force-controlled arm's guarded move (None: off)
    seek_speed: float | None = None
    # any other VG-ACC field (lerobot_ccvla.control.vgacc_config.VGACCConfig), e.g.
    # '{f_demand_on: 10, f_contact_on: 45}'; unknown names and values VGACCConfig refuses are errors
    vgacc: dict[str, Any] = field(default_factory=dict)
    # Hidden per-episode physics: "none" (today's conditions) or "hidden" (latch depth/force, socket offset,
    # board height/stiffness, hinge friction drawn per episode; invisible at 96²; see the README)
    physics_variation: str = "none"
    metrics_path: str | None = (
        None  # JSONL file for per-episode metrics (None: $CCVLA_METRICS_DIR or outputs/)
    )
    # JSONL file for per-episode force profiles (z force at 100 Hz, F_d, stop; for plots), None: off
    trace_path: str | None = None
    render_mode: str = "rgb_array"  # for lerobot-eval's videos
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from lerobot_ccvla_sim.tasks import canonical_task_id

        self.task = canonical_task_id(self.task or "wb_base")
        from lerobot_ccvla_sim.tasks.base import check_physics_variation

        check_physics_variation(self.physics_variation)
        if self.image_size < 16:
            raise ValueError(f"image_size must be >= 16 pixels, got {self.image_size}")
        if self.controller_mode not in CONTROLLER_MODES:
            raise ValueError(
                f"controller_mode must be one of {CONTROLLER_MODES}, got {self.controller_mode!r}"
            )
        # a bad guard force or seek speed is refused here, named by VGACCConfig's own rule
        self.controller_config()
        self._check_policy_rates()
        n_state = len(schema.state_names(self.history_len, self.tcp_history))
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

    def controller_config(self) -> VGACCConfig:
        """The VG-ACC config this env runs: mode, guard, seek, the ``vgacc`` overrides (ValueError if bad)."""
        return vgacc_config_with(
            self.vgacc,
            mode=self.controller_mode,
            breakthrough_drop_n=self.breakthrough_drop_n,
            seek_speed=self.seek_speed,
        )

    def rate_contract(self) -> dict:
        """fps, history length and history period of this env's observations."""
        return schema.rate_contract(self.fps, self.history_len, self.history_period_s)

    def _check_policy_rates(self) -> None:
        """Under ``lerobot-eval --policy.path=<local ccvla checkpoint>``: fail now, with the fix, when the
        checkpoint was trained at other rates than this env produces (lerobot never compares them)."""
        try:
            from lerobot.configs import parser

            path = parser.get_path_arg("policy")
        except Exception:  # not under a lerobot CLI
            return
        check_policy_rates(path, self.rate_contract(), self.tcp_history)

    @property
    def package_name(self) -> str:
        return GYM_NAMESPACE

    @property
    def gym_kwargs(self) -> dict:
        kwargs = {
            "image_size": self.image_size,
            "fps": self.fps,
            "history_len": self.history_len,
            "history_period_s": self.history_period_s,
            "tcp_history": self.tcp_history,
            "controller_mode": self.controller_mode,
            "breakthrough_drop_n": self.breakthrough_drop_n,
            "seek_speed": self.seek_speed,
            "vgacc": dict(self.vgacc),
            "ft_noise_std": self.ft_noise_std,
            "physics_variation": self.physics_variation,
            "metrics_path": self.metrics_path,
            "trace_path": self.trace_path,
            "render_mode": self.render_mode,
        }
        if self.episode_length is not None:
            kwargs["max_episode_steps"] = self.episode_length
        return kwargs
