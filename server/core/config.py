"""The one settings object (pydantic-settings), read once; nothing else reads the environment."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Server settings; each can be set as ``COMANIP_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="COMANIP_", extra="ignore")

    data_dir: Path = Field(default=Path("data"), description="trial files, the SQLite database, exports")
    database_url: str | None = Field(default=None, description="SQLAlchemy URL; default: SQLite in data_dir")
    db_pool_size: int = Field(
        default=10, ge=1, le=200, description="database connections kept open (20 more may be opened under load)"
    )
    db_pool_timeout_s: float = Field(
        default=10.0, gt=0, le=120, description="how long a request waits for a connection before it is answered 503"
    )
    site: str = Field(
        default="main",
        pattern=r"^[a-z0-9][a-z0-9_-]{0,31}$",
        description="this server's site: several sites may share one PostgreSQL database; each runs its own trials "
        "(one at a time per site), recovers only its own and latches its own E-STOP",
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    studies_dir: Path | None = Field(
        default=None, description="extra study definitions (*.toml) besides the bundled ones"
    )
    secret_key: str | None = Field(
        default=None, description="signs tokens and participant links; default: generated once in data_dir"
    )
    admin_password: str | None = Field(
        default=None,
        description="password of the 'admin' operator created on first start; default: random, printed once",
    )
    token_lifetime_s: float = Field(default=12 * 3600.0, gt=0)
    control: Literal["sim", "hardware", "none"] = Field(
        default="sim", description="the control process the server supervises ('none': no robot)"
    )
    realtime: bool = Field(
        default=True,
        description=(
            "run the simulated lab in real time, as a participant would feel it (what `make run` and `comanip serve` "
            "do); "
            "false: as fast as the simulation goes, for scripts and the virtual study (`comanip serve --fast`). "
            "Hardware always runs in real time"
        ),
    )
    viser: bool = Field(default=True, description="serve the live 3D view from the control process")
    viser_port: int = Field(default=0, ge=0, le=65535)
    lsl: bool = Field(
        default=False,
        description="stream the board's pose, the wrenches, the mode and trial markers to the Lab Streaming Layer "
        "from the control process (needs comanip[lsl]: control/runtime/lsl.py)",
    )
    hardware_config: Path | None = Field(
        default=None,
        description="the lab's hardware TOML (with control='hardware'); see control/backends/hardware/backend.py",
    )
    hardware_dry_run: bool = Field(default=False, description="on hardware: read every sensor, command nothing")
    estop_networks: list[str] = Field(
        default=[
            "127.0.0.0/8",
            "::1/128",
            "10.0.0.0/8",
            "172.16.0.0/12",
            "192.168.0.0/16",
            "169.254.0.0/16",
            "fc00::/7",
            "fe80::/10",
        ],
        description="who may press E-STOP without signing in (JSON list of CIDR blocks): loopback and the private "
        "networks a lab sits on; a signed-in operator may from anywhere",
    )
    trusted_proxies: list[str] = Field(
        default=[],
        description="reverse proxies whose X-Forwarded-For names the caller (JSON list of addresses or CIDR blocks); "
        "none by default",
    )
    login_rate_per_user: str = Field(
        default="5/minute",
        description="sign-in attempts allowed per username from one address (a moving window); past it 429",
    )
    login_rate_per_user_total: str = Field(
        default="100/hour",
        description="sign-in attempts allowed per username from all addresses together; past it 429 (an operator may "
        "unlock it)",
    )
    login_rate_per_address: str = Field(
        default="30/minute", description="sign-in attempts allowed per caller address; past it 429"
    )
    estop_rate: str = Field(
        default="10/second",
        description="how often one caller may press E-STOP (the limits library's notation, e.g. '10/second'); past it "
        "the robot still stops",
    )
    estop_rate_total: str = Field(
        default="20/second",
        description="how often all callers together may press E-STOP (latched and audited); past it the robot still "
        "stops",
    )
    estop_listener: bool = Field(
        default=True,
        description="serve E-STOP on a listener process of its own, with its own line to the control worker (nothing "
        "the server process does can slow it)",
    )
    estop_port: int = Field(
        default=0,
        ge=0,
        le=65535,
        description="the E-STOP listener's port on host (0: a free one, shown in GET /api/control as estop_url); fix "
        "it for a foot pedal or a script",
    )

    @field_validator("estop_networks", "trusted_proxies")
    @classmethod
    def _networks(cls, value: list[str]) -> list[str]:
        from server.core.estop import networks

        networks(value)
        return value

    @field_validator(
        "estop_rate", "estop_rate_total", "login_rate_per_user", "login_rate_per_user_total", "login_rate_per_address"
    )
    @classmethod
    def _rate(cls, value: str) -> str:
        from limits import parse

        try:
            parse(value)
        except ValueError:
            raise ValueError(f"not a rate: {value!r} (e.g. '10/second')") from None
        return value

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'comanip.sqlite3').resolve()}"

    @property
    def trials_dir(self) -> Path:
        return self.data_dir / "trials"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
