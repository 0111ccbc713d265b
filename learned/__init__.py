"""Everything that answers ``predict`` beyond the scripted baselines: the :class:`~wheelleg.learned.predictor.Predictor`
protocol and the controller specification that builds any controller (:mod:`wheelleg.learned.predictor`), and the
learned-policy runtime: policy files (ONNX, SB3 zip) as controllers (:mod:`~wheelleg.learned.policy`), observation
history and preview filters (:mod:`~wheelleg.learned.history`), residual actions on a scripted base
(:mod:`~wheelleg.learned.residual`) and rl-zoo3 run folders (:mod:`~wheelleg.learned.zoo_run`).
"""
