"""One evaluation harness for every policy: same starts, same metrics, same statistics.

Modules, in the order data flows through them:

* :mod:`mobman.eval.suite` -- seeded initial conditions, stored as JSON;
* :mod:`mobman.eval.policies` -- controller names, saved SB3 runs, factories;
* :mod:`mobman.eval.runner` -- the episode loop, worker processes, resumable runs;
* :mod:`mobman.eval.results` -- the results folder: its layout, lock, log and repair;
* :mod:`mobman.eval.machine` -- package versions and cores, recorded with every result;
* :mod:`mobman.eval.records` -- per-step records from ``info`` and the reported mode;
* :mod:`mobman.eval.metrics` -- per-episode metrics (policy-agnostic);
* :mod:`mobman.eval.stats` -- Wilson and bootstrap intervals, paired differences;
* :mod:`mobman.eval.summary` -- ``summary.json`` (key names documented there);
* :mod:`mobman.eval.report` -- ``report.md`` and a self-contained ``report.html``, written with
  :mod:`mobman.eval.document`, :mod:`mobman.eval.figures` and :mod:`mobman.eval.animation`;
* :mod:`mobman.eval.reproduce` -- the paper's Section V example;
* :mod:`mobman.eval.cli` -- ``mobman-eval`` / ``python -m mobman.eval``.

The harness's own speed is measured by ``python benchmarks/harness_overhead.py`` (against a bare
loop) and ``python benchmarks/harness.py`` (whole commands), from the repository root.
"""
