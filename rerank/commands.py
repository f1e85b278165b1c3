"""The console-script entry points of rerank's Hydra commands, light until the config is good.

``rerank-eval``, ``rerank-demo``, ``rerank-render`` and ``rerank-improve`` (pyproject.toml) point
here rather than at the ``main`` of :mod:`rerank.evaluate`, :mod:`rerank.demo`, ... because
those modules import the whole stack (torch, torchrl, MuJoCo) when they are imported: named as
``"module:function"`` strings, the run functions are imported only after the config has been
composed and checked (:func:`rl.cli.hydra_command`), so ``--help``, ``--cfg job`` and a config
error answer at once. ``python -m rerank.evaluate`` (each module's own ``main``) runs the same
command.
"""

from __future__ import annotations

from rl.cli import hydra_command

evaluate_main = hydra_command("evaluate", "rerank.evaluate:evaluate", "rerank-eval")
demo_main = hydra_command("demo", "rerank.demo:run_demo", "rerank-demo")
render_main = hydra_command("render", "rerank.render:render_dataset", "rerank-render")
improve_main = hydra_command("improve", "rerank.improve:run_improve", "rerank-improve")
