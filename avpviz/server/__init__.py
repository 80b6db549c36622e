"""Serving a class: the Voila launcher and its guards, the kernel fork, the training worker.

The only part of avpviz that imports tornado or jupyter_server. The science (vehicle,
dataset, features, models, evaluate, threshold) and the panels (``avpviz.ui``) never import
from here, except the Train panel, which hands its training to
:mod:`avpviz.server.training_worker` (a worker process; it imports neither tornado nor
jupyter_server).

- :mod:`~avpviz.server.launch`: ``avpviz app``: Voila's command line, the request guards,
  the kernel bound, the Jupyter Server extension for Binder;
- :mod:`~avpviz.server.kernel_fork`: page kernels forked from a pre-imported fork parent;
- :mod:`~avpviz.server.training_worker`: the Train panel's cross-validation in a worker
  process that can die out of memory without taking the page's kernel with it;
- ``templates/``: the ``avpviz`` Voila template (package data).
"""
