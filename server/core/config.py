"""The one settings object (pydantic-settings), read once; nothing else reads the environment."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Server settings; each can be set as ``COMANIP_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="COMANIP_", extra="ignore")

    data_dir: Path = Field(default=Path("data"), description="trial files, the SQLite database, exports")
    database_url: str | None = Field(default=None, description="SQLAlchemy URL; default: SQLite in data_dir")
    host: str = "127.0.0.1"
    port: int = 8000
    studies_dir: Path | None = Field(default=None, description="extra study definitions (*.toml) besides the bundled ones")
    secret_key: str | None = Field(default=None, description="signs tokens and participant links; default: generated once in data_dir")
    admin_password: str | None = Field(default=None, description="password of the 'admin' operator created on first start; default: random, printed once")
    token_lifetime_s: float = Field(default=12 * 3600.0, gt=0)
    control: Literal["sim", "hardware", "none"] = Field(default="sim", description="the control process the server supervises ('none': no robot)")
    realtime: bool = Field(default=False, description="run the control loop in real time (a person in the loop)")
    viser: bool = Field(default=True, description="serve the live 3D view from the control process")
    viser_port: int = Field(default=0, ge=0, le=65535)
    hardware_config: Path | None = Field(default=None, description="the lab's hardware TOML (with control='hardware'); see control/backends/hardware/backend.py")
    hardware_dry_run: bool = Field(default=False, description="on hardware: read every sensor, command nothing")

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
