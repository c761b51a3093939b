"""Learning the LPAC policy: expert and DAgger data (``dataset``), batching, the training recipe
(``train``, ``schedule``, ``feature_cache``), the symmetry-bias correction (``equivariance``)
and the policy's benchmarks. Inference (``lpac_physics.policy``) never imports this package."""
