"""Command-line tools: ``vi-planner plan`` (:mod:`.cli`), ``vi-planner replay``
(:mod:`.replay`) and the plan plot (:mod:`.plotting`)."""
