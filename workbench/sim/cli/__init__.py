"""The sample world's commands: :mod:`.generate` (``python -m workbench.generate``) and
:mod:`.fit_detector` (``python -m workbench.sim.fit_detector``)."""
