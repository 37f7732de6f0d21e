"""Foreign checkpoints -> PAD pretrained_model folders (`lerobot-pad-import-checkpoint`).

    common      : safe loading (an allow-list unpickler), shape-checked tensor map, the report table
    dit         : ImageNet DiT (facebookresearch/DiT) -> JointDiT, the paper's initialisation
    pad_authors : the PAD authors' checkpoints (Robert-gyj/Prediction_with_Action) -> JointDiT
    importer    : file -> PadConfig -> PadPolicy -> folder (features, processors, atomic write)

model/ knows nothing of this package; this package builds on model/ and the policy.
"""

FORMATS = ("dit", "pad-authors")  # the foreign checkpoints lerobot-pad-import-checkpoint reads
PATCH_INITS = ("replicate", "noisy_only")  # how DiT's patch embedding is widened to the k+1 latents
