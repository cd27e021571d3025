"""The validation study, not installed with the package: the continuous reference
solutions and baseline B (:mod:`.reference`), the integrator's properties
(:mod:`.validation`) and the figures of docs/validation.md (:mod:`.figures`).  The node
and the command-line tools never import it; the tests, ``benchmarks/`` and ``docs/`` do."""
