"""What every Hydra command shares: where the configs are, and how a run reports a mistake.

The configs are written in the repository's ``configs/`` folder, which installs as the package
``rl.configs`` (pyproject.toml), so every command finds them through Hydra's ``pkg://`` search
path from any folder, editable install or not; every config is checked against its schema
(:mod:`rl.schemas`) as it is composed. :func:`hydra_command` turns a function of a plain
config dict into a console-script entry point; a ``ValueError`` or ``FileNotFoundError`` it
raises (bad input: a wrong task for a critic, a missing dataset), or a
:class:`~rl.errors.SetupError` (a missing system library, such as an OpenGL backend), is printed as one line,
``<command>: error: <message>``, and the command exits with status 2, instead of a traceback
(``RERANK_TRACEBACK=1`` shows the traceback).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

from rl.errors import SetupError

CONFIG_PATH = "pkg://rl.configs"
USER_ERRORS = (ValueError, FileNotFoundError, SetupError)  # SetupError: a missing system library, e.g. OpenGL


def hydra_command(config_name: str, run: Callable[[dict], Any], prog: str) -> Callable[[], None]:
    """A ``main()`` that composes ``config_name`` (command-line overrides applied) and calls
    ``run`` on it as a plain dict, with interpolations resolved."""
    import hydra
    from omegaconf import DictConfig, OmegaConf

    from rl import schemas

    schemas.register()

    @hydra.main(version_base=None, config_path=CONFIG_PATH, config_name=config_name)
    def _main(cfg: DictConfig) -> None:
        from rl.device import flush_denormals

        try:
            with flush_denormals():  # the command's process: tiny floats slow CPU arithmetic many-fold
                run(OmegaConf.to_container(cfg, resolve=True, enum_to_str=True))
        except USER_ERRORS as e:
            if os.environ.get("RERANK_TRACEBACK"):
                raise
            print(f"{prog}: error: {e}", file=sys.stderr)
            sys.exit(2)

    def main() -> None:
        _main()

    main.__doc__ = f"``{prog}``: see configs/{config_name}.yaml"
    return main


def compose(config_name: str, overrides: list[str] | None = None) -> dict:
    """The config a command would run with these overrides, as a plain dict (for library use)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from omegaconf import OmegaConf

    from rl import schemas

    from hydra.errors import ConfigCompositionException

    schemas.register()
    with initialize_config_module(config_module="rl.configs", version_base=None):
        try:
            cfg = hydra_compose(config_name=config_name, overrides=list(overrides or []))
        except ConfigCompositionException as e:  # the reason is in the cause: say it in one message
            raise ValueError(f"{e}: {e.__cause__}" if e.__cause__ else str(e)) from e
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
