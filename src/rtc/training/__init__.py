"""Expert data and behaviour cloning of the flow policy (conditional flow matching), by concern:
``data`` (collection), ``config`` (``TrainConfig``), ``objectives`` (the losses), ``loop``
(``train``), ``checkpoints``.

``collect`` rolls the task's scripted expert closed-loop with the task's action noise and keeps,
for every visited step, the observation and the next H *commanded* expert actions (padded with the
last one after the episode ends), until it has the requested number of transitions.

``train`` is one recipe for every task (nothing in it is tuned per task), the standard one for
flow and diffusion policies:

- **observation normalisation** from the training data (mean and standard deviation per
  dimension, the standard deviation floored so that a constant feature is not blown up), stored
  inside the model and its checkpoint (``rtc.models.ObsNorm``): no consumer can forget it;
- **a budget in gradient steps**, not epochs, so that every task gets the same compute whatever
  its episode length; an "epoch" below is one pass over the training transitions;
- **AdamW with linear warm-up and cosine decay** of the learning rate (warm-up keeps the first
  steps stable at a high peak rate; the decay lets the last steps settle);
- **an exponential moving average of the weights** (decay ramped up as ``(1 + k) / (10 + k)``
  early on, then capped): the EMA is the policy that is evaluated and saved, as in Diffusion
  Policy and pi0, because raw late-training weights jitter from batch to batch;
- **a held-out validation loss**: whole episodes are held out (neighbouring transitions of one
  episode are near-copies, so a split by transition would leak); the loss is computed with fixed
  noise and flow times on the EMA weights after every epoch;
- **the weak BID policy** is the EMA after a fixed fraction of the steps (the paper's weak policy
  is an early checkpoint: epoch 8 of 32, a quarter).

Checkpoints are Flax msgpack files of the whole model state (parameters and observation
statistics) plus a JSON sidecar.
"""

from rtc.training.checkpoints import load_checkpoint, save_checkpoint, with_params
from rtc.training.config import TrainConfig
from rtc.training.data import Dataset, collect
from rtc.training.loop import TrainResult, obs_statistics, split_episodes, train
from rtc.training.objectives import diffusion_loss, flow_matching_loss

__all__ = [
    "Dataset",
    "TrainConfig",
    "TrainResult",
    "collect",
    "diffusion_loss",
    "flow_matching_loss",
    "load_checkpoint",
    "obs_statistics",
    "save_checkpoint",
    "split_episodes",
    "train",
    "with_params",
]
