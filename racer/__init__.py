"""racer: a TorchRL framework for learning racing agents in TORCS over SCR.

Entry points: ``racer.envs.TorcsEnv`` (the environment), ``python -m racer.doctor``
(what is installed and what is missing).
"""

__version__ = "0.1.0"
