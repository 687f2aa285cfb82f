"""PyTorch mirrors of the Rust networks and training steps, for the reference timings in
``scripts/torch_train_bench.py`` and ``scripts/torch_denoiser.py``.

torch is not a dependency of diar-sim (``pip install torch`` by hand). Importing this package or
:mod:`.config` needs no torch; the other modules (:mod:`.blocks`, :mod:`.networks`,
:mod:`.diffusion`, :mod:`.optim`, :mod:`.replay`, :mod:`.stages`, :mod:`.safetensors`) do. Every
size comes from the resolved Rust ``TrainConfig`` (:mod:`.config`), none is written here.
"""
