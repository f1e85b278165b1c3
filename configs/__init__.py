"""The Hydra configs of every command, installed as the package ``rl.configs`` (see pyproject.toml)
so that the console scripts find them wherever they run (``pkg://rl.configs``)."""
