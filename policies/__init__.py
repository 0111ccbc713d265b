"""The committed policies, shipped as package data so that ``policy:NAME`` resolves from any directory
(:func:`wheelleg.learned.predictor.committed_policies`). One folder per policy: ``model.onnx`` (what runs),
``MODEL_CARD.md``, and the training run's files (``model.zip``, ``vecnormalize.pkl``, ``config.json``, ...)."""
