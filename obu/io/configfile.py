"""Reading OBU configuration files (shell): ``config/obu.toml`` and any TOML, as one ConfigError.

The schema and validation are pure (``obu/core/config.py``); this module only reads files.
"""

from __future__ import annotations

import copy
import functools
import json
import tomllib
from pathlib import Path
from typing import Any

from obu.core.config import ConfigError, ObuConfig, apply_overrides

REPO_CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
DEFAULT_OBU_CONFIG_PATH = REPO_CONFIG_DIR / "obu.toml"


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning every failure (missing, unreadable, not UTF-8, not TOML) into one
    ConfigError naming the file; nothing else escapes."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: no such file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:  # tomllib decodes the bytes first: not UTF-8, not TOML
        raise ConfigError(f"{p}: not valid TOML (not UTF-8 text): {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from exc


def read_json(path: str | Path) -> dict[str, Any]:
    """A config tree stored as a JSON object, every failure one ConfigError naming the file."""
    p = Path(path)
    try:
        tree = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: no such file") from exc
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{p}: not a readable JSON config: {exc}") from exc
    if not isinstance(tree, dict):
        raise ConfigError(f"{p}: a config is a JSON object of sections")
    return tree


def load_obu_config(path: str | Path | None = None, overrides: list[str] | None = None) -> ObuConfig:
    """Load ``config/obu.toml`` (or ``path``: TOML, or the same tree as ``.json``, such as a run
    folder's ``obu-config.json``), apply ``section.key=value`` overrides, validate; raises
    ConfigError (only) for anything wrong with the file or the overrides."""
    p = Path(path) if path is not None else DEFAULT_OBU_CONFIG_PATH
    tree = apply_overrides(read_json(p) if p.suffix == ".json" else read_toml(p), overrides)
    try:
        return ObuConfig.from_tree(tree, base_dir=p.resolve().parent)
    except ConfigError as exc:  # which file: the message names only the section and key
        raise ConfigError(f"{p}: {exc}") from None


def default_obu_tree() -> dict[str, Any]:
    """The parsed default config/obu.toml, for simbridge to merge scenario overrides into (a copy
    of the file as first read: every scenario validation asks for it)."""
    return copy.deepcopy(_default_tree())


@functools.cache
def _default_tree() -> dict[str, Any]:
    return read_toml(DEFAULT_OBU_CONFIG_PATH)
