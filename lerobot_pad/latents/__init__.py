"""The latent cache: the frozen encoders' latents of every stored frame, computed once per dataset and
read by training instead of decoding and encoding frames at every step.

- `store`: the on-disk store (format, completeness marker, fingerprints of the encoder it was built with);
- `frames`: a dataset's frames and vector columns read once, episode by episode, to fill it;
- `training`: what `PadPolicy` trains from (`TrainingLatents`: the cache key, opening or building the
  caches of a dataset, the latents of a batch's samples).

`lerobot-pad-cache-latents` (lerobot_pad/cli/cache_latents.py) builds one ahead of training.
"""
