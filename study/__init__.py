"""The validation study, not installed with the package: the continuous reference
solutions and baseline B (:mod:`.reference`) and the integrator's properties
(:mod:`.validation`).  The node and the command-line tools never import it; the tests,
``benchmarks/`` and ``docs/`` do."""
