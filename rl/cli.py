"""What every Hydra command shares: where the configs are, and how a run reports a mistake.

The configs are written in the repository's ``configs/`` folder, which installs as the package
``rl.configs`` (pyproject.toml), so every command finds them through Hydra's ``pkg://`` search
path from any folder, editable install or not; every config is checked against its schema
(:mod:`rl.schemas`) as it is composed, and then for what types cannot say (:func:`rl.config.check`:
a key ``+key=`` added that the schema lacks, a size below its bound such as ``episodes=0``).

:func:`hydra_command` turns a function of a plain config dict into a console-script entry point;
a ``ValueError`` or ``FileNotFoundError`` it raises (bad input: a wrong task for a critic, a
missing dataset), or a :class:`~rl.errors.SetupError` (a missing system library, such as an
OpenGL backend), is printed as one line, ``<command>: error: <message>``, and the command exits
with status 2, instead of a traceback (``RERANK_TRACEBACK=1`` shows the traceback). A mistake in
the config itself (a misspelt key or task, a value outside a choice) is the same one line, with a
close match (``did you mean 'episodes'?``), before anything is imported beyond Hydra and the
schemas: the run function may be named ``"module:function"`` so that the stack (torch, torchrl,
MuJoCo) loads only once the config is known to be good, and ``--help`` or ``--cfg job`` answer
without it.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from rl.errors import SetupError
from rl.config import check, keys_of, unknown_key

CONFIG_PATH = "pkg://rl.configs"
USER_ERRORS = (ValueError, FileNotFoundError, SetupError)  # SetupError: a missing system library, e.g. OpenGL

#: Hydra's flags under which the command does not compose its own config the plain way (Hydra's
#: help, shell completion, another config, a sweep): :func:`front_door` leaves them to Hydra
_LEFT_TO_HYDRA = (
    "hydra_help",
    "shell_completion",
    "multirun",
    "config_path",
    "config_name",
    "config_dir",
    "experimental_rerun",
    "info",
)

Run = Callable[[Any], Any]  # takes the command schema instance


def hydra_command(config_name: str, run: Run | str, prog: str) -> Callable[[], None]:
    """A ``main()`` that composes ``config_name`` (command-line overrides applied), checks it and
    calls ``run`` on it as its schema's instance (:mod:`rl.config`), with interpolations resolved.

    ``run`` is the function or its ``"module:function"`` path, imported only after the config
    has been composed and checked (the light start-up of ``--help`` and of a config error)."""
    import hydra
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import MissingMandatoryValue

    from rl import schemas

    schemas.register()

    @hydra.main(version_base=None, config_path=CONFIG_PATH, config_name=config_name)
    def _main(cfg: DictConfig) -> None:
        try:
            check(cfg)  # again here: a multirun job is not pre-checked
            target = resolve_run(run)
            from rl.device import flush_denormals

            try:
                instance = OmegaConf.to_object(cfg)  # the command's schema instance (rl.config)
            except MissingMandatoryValue as e:  # a ??? the command line left unset: one line, no traceback
                raise ValueError(f"{e.full_key} is not set: pass {e.full_key}=... on the command line") from e
            with flush_denormals():  # the command's process: tiny floats slow CPU arithmetic many-fold
                target(instance)
        except USER_ERRORS as e:
            _fail(prog, e)
        except KeyboardInterrupt:  # Ctrl-C where the run handles no signals (imports, set-up, training): no traceback
            if os.environ.get("RERANK_TRACEBACK"):
                raise
            print(f"{prog}: interrupted", file=sys.stderr)
            sys.exit(130)

    def main() -> None:
        if not front_door(config_name, sys.argv[1:], prog):
            _main()

    main.__doc__ = f"``{prog}``: see configs/{config_name}.yaml"
    return main


def resolve_run(run: Run | str) -> Run:
    """``run`` itself, or the function a ``"package.module:function"`` string names (imported now)."""
    if callable(run):
        return run
    module, sep, name = run.partition(":")
    if not sep or not module or not name:
        raise TypeError(f"a run target is a function or 'module:function', got {run!r}")
    return getattr(importlib.import_module(module), name)


def _fail(prog: str, e: BaseException) -> None:
    """Print ``prog: error: message`` and exit 2 (re-raise under ``RERANK_TRACEBACK=1``)."""
    if os.environ.get("RERANK_TRACEBACK"):
        raise e
    print(f"{prog}: error: {e}", file=sys.stderr)
    sys.exit(2)


def _is_hydra_override(override: str) -> bool:
    """``hydra.run.dir=...``, ``+hydra.job.env_set.X=1``, ``hydra/launcher=...``: Hydra's own settings."""
    return override.lstrip("~+").startswith(("hydra.", "hydra/", "hydra="))


def front_door(config_name: str, argv: Sequence[str], prog: str) -> bool:
    """What the command line asks for, answered before ``hydra.main`` where that is faster and
    clearer; ``True`` when it has been answered (``--help``), ``False`` to go on to Hydra.

    The config is composed and checked as ``hydra.main`` is about to; a mistake is printed as one
    line and the command exits 2, before Hydra sets up a run. (Hydra's own report of a bad
    override is several lines, and for a misspelt task lists the schemas' internal entries as
    options; this one names the valid keys or options and the closest.) ``--help`` is printed from
    Hydra's help template (:func:`app_help`). Left to Hydra: its other flags (``--hydra-help``,
    ``--info``, shell completion), another config (``--config-name``), a multirun (a sweep is not
    one config; each job is still checked by :func:`rl.config.check`) and, with ``--help``,
    overrides of ``hydra.*`` itself (they may change the help)."""
    from hydra._internal.utils import get_args_parser  # the parser hydra.main uses on these argv

    try:
        args = get_args_parser().parse_args(list(argv))
    except SystemExit:  # argparse's own error (or --version): Hydra says it again, its way
        return False
    if any(getattr(args, flag, None) for flag in _LEFT_TO_HYDRA):
        return False
    overrides = [o for o in args.overrides if not _is_hydra_override(o)]
    if args.help and len(overrides) != len(args.overrides):
        return False
    try:
        if args.help:
            print(app_help(config_name, overrides, prog, resolve=args.resolve))
            return True
        compose_checked(config_name, overrides)
    except USER_ERRORS as e:
        _fail(prog, e)
    return False


def app_help(config_name: str, overrides: Sequence[str], prog: str, resolve: bool = False) -> str:
    """The text of ``<command> --help``: Hydra's help template (``hydra.help``) filled in as Hydra
    fills it, from one composition; a mistake in the overrides is the one-line ``ValueError``.

    Hydra's own ``--help`` lists every config group, its own included, and copies the whole
    config store for each listing (some 60 copies, seconds on a busy machine); this lists the
    command's groups once each, without the schemas' internal entries (``robot_schema``)."""
    import string

    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import get_args_parser
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from rl import schemas

    with _config_module(job_name=prog):
        cfg, template = _compose(config_name, overrides, help_template=True)
        loader = GlobalHydra.instance().config_loader()
        lines = []
        for group in sorted(g for g in loader.list_groups("") if g != "hydra"):
            options = sorted(o for o in loader.get_group_options(group) if not schemas.is_schema_option(o))
            lines.append(f"{group}: {', '.join(options)}\n")
    return string.Template(template).safe_substitute(
        FLAGS_HELP=Hydra.format_args_help(get_args_parser()),
        HYDRA_CONFIG_GROUPS="(see --hydra-help)\n",
        APP_CONFIG_GROUPS="".join(lines),
        CONFIG=OmegaConf.to_yaml(cfg, resolve=resolve),
    )


def compose_checked(config_name: str, overrides: Sequence[str] = ()) -> Any:
    """The composed and checked ``DictConfig``; any mistake is a one-line ``ValueError``."""
    with _config_module():
        return _compose(config_name, overrides)[0]


@contextlib.contextmanager
def _config_module(job_name: str = "app") -> Iterator[None]:
    """Hydra initialised on this package's configs (a context manager; it restores Hydra's state).

    Inside a running command (a command that composes another's config, ``rerank-demo``'s
    collection) Hydra is already initialised by ``hydra.main``: that Hydra is set aside for the
    composition and put back after it."""
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from rl import schemas

    schemas.register()
    outer = GlobalHydra.instance().hydra
    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module="rl.configs", version_base=None, job_name=job_name):
            yield
    finally:
        GlobalHydra.instance().hydra = outer


def _compose(config_name: str, overrides: Sequence[str], help_template: bool = False) -> tuple[Any, str]:
    """``(cfg, help template)``: the job config composed (inside :func:`_config_module`) and
    checked, and with ``help_template`` Hydra's ``hydra.help.template`` resolved (else ``""``)."""
    from hydra import compose as hydra_compose
    from hydra.errors import HydraException
    from omegaconf import OmegaConf, open_dict
    from omegaconf.errors import OmegaConfBaseException

    try:
        cfg = hydra_compose(config_name=config_name, overrides=list(overrides), return_hydra_config=help_template)
    except HydraException as e:
        raise ValueError(explain(e, config_name)) from e
    template = ""
    if help_template:
        template = str(cfg.hydra.help.template)  # resolves its ${hydra.help.header} and ${hydra.help.footer}
        with open_dict(cfg):
            del cfg["hydra"]
    check(cfg)
    try:  # an interpolation that cannot resolve fails here, not in the middle of the run
        OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as e:
        raise ValueError(_reason(e)) from e
    return cfg, template


def compose(config_name: str, overrides: list[str] | None = None) -> Any:
    """The config a command would run with these overrides, as its schema's instance (for library
    use: ``collect(compose("collect", ["task=reach", "policy=scripted"]))``); a mistake in it is a
    ``ValueError`` with the command's one-line message."""
    from omegaconf import OmegaConf
    from omegaconf.errors import MissingMandatoryValue

    try:
        return OmegaConf.to_object(compose_checked(config_name, overrides or []))
    except MissingMandatoryValue as e:  # a ??? left unset: the config is not one a command could run
        raise ValueError(f"{e.full_key} is not set: pass the override {e.full_key}=...") from e


def override(key: str, value: str | Sequence[str]) -> str:
    """The override ``key=value`` that sets ``key`` to exactly ``value``, a string or a list of
    strings (for :func:`compose`): quoted, so that a path holding a comma, a quote, a bracket or
    ``${`` stays that path."""
    if not isinstance(value, str):
        return f"{key}=[{','.join(_quoted(v) for v in value)}]"
    return f"{key}={_quoted(value)}"


def _quoted(value: str) -> str:
    """``value`` as a quoted string of Hydra's override grammar, which OmegaConf reads back as ``value``."""
    value = re.sub(r"(\\*)\$\{", lambda m: m.group(1) * 2 + "\\${", str(value))  # OmegaConf: no interpolation
    value = re.sub(r"(\\*)'", lambda m: m.group(1) * 2 + "\\'", value)  # Hydra: the quote, and backslashes before it
    return "'" + re.sub(r"(\\+)$", lambda m: m.group(1) * 2, value) + "'"  # ... and before the closing quote


# ----------------------------------------------------------------------------- Hydra's errors, one line
def explain(e: Exception, config_name: str) -> str:
    """One line for Hydra's report of a composition mistake, with a close match where one is
    known: an unknown key (``did you mean 'episodes'?``), an unknown option of a config group
    (``task=lift_cub``: the tasks, and ``lift_cube``), a value outside a choice."""
    from hydra.errors import MissingConfigException, OverrideParseException
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException

    from rl import schemas
    from rl.suggest import did_you_mean

    cause = e.__cause__ or e.__context__  # Hydra chains some with `from`, re-raises others inside `except`
    if isinstance(e, OverrideParseException):
        message = _one_line(e.message)
        return message if e.override in message else f"{e.override}: {message}"
    if isinstance(e, MissingConfigException) and e.missing_cfg_file and "/" in e.missing_cfg_file:
        group, _, name = e.missing_cfg_file.rpartition("/")
        options = sorted(o for o in (e.options or []) if not schemas.is_schema_option(o))
        hint = did_you_mean(name, options)
        return f"unknown {group} '{name}'; the {group} options are {', '.join(options)}" + (f": {hint}" if hint else "")
    if isinstance(cause, (ConfigAttributeError, ConfigKeyError)) and getattr(cause, "key", None) is not None:
        key, full = str(cause.key), str(cause.full_key or cause.key)
        prefix = full[: -len(key)] if full.endswith(key) else ""
        known = [k for k in keys_of(cause) if prefix or k != "hydra"]  # the root holds Hydra's own node while composing
        return unknown_key(key, known, prefix)
    not_in_defaults = re.match(r"Could not override '([^']+)'\. No match in the defaults list", str(e))
    if not_in_defaults and "." not in not_in_defaults.group(1):  # a group the command has not: a key it does not know
        schema = schemas.COMMANDS.get(f"{config_name}_schema")
        if schema is not None:
            from dataclasses import fields

            return unknown_key(not_in_defaults.group(1), [f.name for f in fields(schema)])
    if isinstance(cause, OmegaConfBaseException):
        merging = re.match(r"Error merging override (.+)", str(e).splitlines()[0])
        reason = _reason(cause)
        choice = re.match(r"Invalid value '(.*)', expected one of \[(.*)\]", reason)
        hint = did_you_mean(choice.group(1), [c.strip() for c in choice.group(2).split(",")]) if choice else ""
        return (f"{merging.group(1)}: " if merging else "") + reason + (f": {hint}" if hint else "")
    return _one_line(str(e))


def _reason(error: Exception) -> str:
    """An OmegaConf error's message in one line (:func:`rl.config.explain_omegaconf_error`)."""
    from rl.config import explain_omegaconf_error

    return explain_omegaconf_error(error)


def _one_line(message: str) -> str:
    from rl.config import one_line

    return one_line(message)
