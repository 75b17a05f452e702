"""Service settings (pydantic-settings): every field can be set by an environment variable ``DOORKIT_<FIELD>``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

REPO_ROOT = Path(__file__).resolve().parents[2]


class Settings(BaseSettings):
    """Configuration of one service instance. Units are in the field names or descriptions."""

    model_config = SettingsConfigDict(env_prefix="DOORKIT_", extra="ignore")

    data_dir: Path = Field(Path("data"), description="blobs (captures, clouds, maps), job logs, the SQLite file")
    database_url: str | None = Field(
        None, description="SQLAlchemy URL; default sqlite:///<data_dir>/doorkit.sqlite. PostgreSQL: "
        "postgresql+psycopg://user:pass@host/db")
    database_wait_s: float = Field(60.0, ge=0, description="how long a start waits for the database to accept "
                                   "connections [s] (a PostgreSQL container started beside the service)")
    api_token: str | None = Field(None, description="Bearer token required for every write; unset = open writes")
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="origins allowed by CORS (comma-separated in the environment)")
    max_upload_mb: float = Field(64.0, gt=0, description="largest accepted request body [MB = 2**20 bytes]")
    # -- upload limits (docs/api.md "Limits"): checked before anything is inflated, decoded or written --
    capture_max_frames: int = Field(300, ge=1, le=100_000, description="frames of one capture (npz, PNG, bag)")
    capture_max_pixels: int = Field(3840 * 2160, ge=1, description="width x height of one capture frame "
                                    "[pixels], from the array or image header before decoding (4K UHD)")
    capture_max_decompressed_mb: float = Field(256.0, gt=0, description="a capture .npz's arrays together once "
                                               "inflated, each member by its declared size before inflating and by "
                                               "the bytes it inflates to while reading [MB]; also the decoded "
                                               "images a recording import holds for pairing")
    capture_max_arrays: int = Field(64, ge=1, description="members (arrays) of a capture .npz")
    map_max_yaml_kb: float = Field(16.0, gt=0, description="a map_server YAML [kB = 1024 bytes]: one is ~200 "
                                   "bytes, and PyYAML parses a hostile flow list at only ~50 kB/s")
    map_max_yaml_depth: int = Field(8, ge=2, le=64, description="nesting of collections in a map YAML (aliases "
                                    "are refused outright)")
    map_max_image_pixels: int = Field(4096 * 4096, ge=1, description="width x height of a map image [pixels], "
                                      "from its header before decoding")
    recording_max_disk_mb: float = Field(100.0, gt=0, description="temporary disk a ROS bag / MCAP upload may "
                                         "take once unpacked: a zipped rosbag2 folder's members by declared size "
                                         "before extracting and by actual size while extracting [MB]")
    recording_max_zip_members: int = Field(10_000, ge=1, description="entries of a zipped rosbag2 folder")
    base_url: str = Field("http://127.0.0.1:8000", description="this service's own URL (viser write-back, demo robot)")
    viser_enabled: bool = Field(True, description="start the viser 3D view (app.viz) with the service")
    viser_host: str = Field("127.0.0.1", description="bind address of the viser 3D view: loopback unless set "
                            "(serve --viser-host); serve refuses a public one without api_token")
    viser_port: int = Field(8081, ge=1, le=65535)
    foxglove_port: int | None = Field(None, ge=0, le=65535,
                                      description="live Foxglove WebSocket server port (0: any free one); unset = off")
    foxglove_host: str = Field("127.0.0.1", description="bind address of the live Foxglove server (read-only, no "
                               "auth of its own): loopback unless set; serve refuses a public one without api_token")
    doordetect_dir: Path | None = Field(
        None, validation_alias=AliasChoices("DOORKIT_DOORDETECT_DIR", "DOORKIT_DATA", "doordetect_dir"),
        description="DoorDetect dataset folder (for training jobs)")
    web_dir: Path = Field(REPO_ROOT / "web", description="static browser console served at /")
    default_detector: str = Field("prior", description="handle detector when a request names none: prior | torch")
    detector_network: str | None = Field(None, description="which shipped network 'torch' runs: lite0 (EfficientNet-"
                                         "Lite0 from ImageNet) | residual (the earlier one); unset = the "
                                         "pipeline's default (DOORKIT_DETECTOR_NETWORK is read by the CLI too)")

    @field_validator("detector_network")
    @classmethod
    def _known_network(cls, value: str | None) -> str | None:
        from pipeline.perception.detectors.runtime import SHIPPED_NETWORKS

        if value is not None and value.strip().lower() not in SHIPPED_NETWORKS:
            raise ValueError(f"detector_network: expected one of {', '.join(sorted(SHIPPED_NETWORKS))}, got {value!r}")
        return None if value is None else value.strip().lower()
    replan_xi_m: float = Field(0.02, ge=0, description="replanning threshold xi on se3_distance [m]")
    replan_w_m_per_rad: float = Field(0.1, ge=0, description="rotation weight of se3_distance [m/rad]")
    live_replan: bool = Field(True, description="build a new plan when a live estimate trips the replanning rule")
    live_cloud_points: int = Field(30_000, ge=0, description="points per live frame sent to event subscribers")
    display_cloud_points: int = Field(200_000, ge=1, description="points kept in a capture's display cloud")
    live_state_write_period_s: float = Field(0.5, ge=0, description="least time between robot-state DB writes")
    live_detect_threads: int = Field(2, ge=1, le=32, description="threads of a worker that detect live frames: "
                                     "every robot's newest frame waits for one in arrival order (more threads than "
                                     "cores only share them, and the GIL, more finely)")
    plan_processes: int = Field(2, ge=0, le=16, description="planner processes of a worker (niced plan_nice): "
                                "plans share no GIL with the live path, and a plan stuck until its time limit "
                                "holds up only its own; 0: on plan_threads threads of the worker")
    plan_threads: int = Field(2, ge=1, le=16, description="with plan_processes 0: plans a worker builds at once")
    plan_nice: int = Field(10, ge=0, le=19, description="how far below the live path plans run (nice steps): "
                           "operators building plans never starve robots' frames")
    plan_time_limit_s: float = Field(20.0, gt=0, le=600, description="wall-clock limit of one plan [s] (requests "
                                     "and live replans): the planner stops there and the plan is stored refused "
                                     "with the reason; a planner process that does not stop 2 s later is killed "
                                     "and replaced")
    ws_deflate: bool = Field(False, description="offer permessage-deflate on websockets: off, since inflating a "
                             "robot's megabyte frames runs in the event loop every socket shares (a robot on a thin "
                             "link sends np.savez_compressed frames instead, inflated in a worker thread)")
    job_workers: int = Field(1, ge=1, le=8, description="background jobs run at once")
    ray_address: str | None = Field(None, description="eval and detect-batch jobs run on Ray: a cluster's address "
                                    "(ray://host:10001 or host:6379), or 'local' for a Ray in the job's process "
                                    "(detect-batch: in the service's, started at its first batch); unset: the "
                                    "process pool, and detect-batch in the service's threads (docs/scaling.md)")
    detect_batch_workers: int = Field(1, ge=1, le=32, description="captures a detect-batch job detects at once "
                                      "without Ray: threads in the service process (1: one after another in the "
                                      "job's thread); with ray_address=local, the CPUs of that Ray")
    demo: bool = Field(False, description="seed maps/office and stream a simulated robot (doorkit serve --demo)")
    demo_map_dir: Path = Field(REPO_ROOT / "maps" / "office")
    demo_rate_hz: float = Field(1.0, gt=0, description="frame rate of the demo's simulated robot [Hz]")
    demo_seed: int = Field(0, description="seed of the demo's simulated door scene")
    trial_dir: Path | None = Field(None, description="a trial record folder (trial.npz + trial.json, from "
                                   "doorkit trial --out DIR) the 3D view plays back (doorkit serve --trial DIR)")

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value):
        if isinstance(value, str):
            return [o.strip() for o in value.split(",") if o.strip()]
        return value

    @field_validator("default_detector")
    @classmethod
    def _known_detector(cls, value: str) -> str:
        if value not in ("prior", "torch"):
            raise ValueError("default_detector: must be prior or torch")
        return value

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'doorkit.sqlite').resolve()}"

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 2**20)


def get_settings() -> Settings:
    return Settings()
