"""The network N (configs ``paper`` and ``small``), its loss, training step, loop, evaluation and checkpoints.

``network``: ``SatsNetwork`` (encode / observe / predict, and ``__call__`` for
training).  ``losses``: eq. 5 with the ground-truth transition row.
``train``: the jitted data-parallel ``train_step`` and ``train_and_evaluate``.
``evaluate``: held-out metrics.  ``input_pipeline``: dataset folders or
in-memory examples as batches.  ``checkpoints`` and ``report``: what a run
leaves in its workdir.  ``cli``: ``sats train``.
"""

from sats_jax.model.configs import Config, ModelConfig, TrainConfig, get_config  # noqa: F401
from sats_jax.model.network import (  # noqa: F401
    RecurrentState, SatsNetwork, init_params, initial_carry, param_count, transition_probs)
from sats_jax.model.train import (  # noqa: F401
    TrainResult, TrainState, TrainingError, create_train_state, train_and_evaluate, train_step_fn)
