"""The benches: scripts that measure the estimator and the plugin (accuracy against simulated and real
truths, false alarms, hostile links, kills, damaged logs, speed) and write what they found as tables.

Run one from the repository root, in its venv::

    python -m bench.NAME            # e.g. python -m bench.paper_scenarios
    python -m bench.NAME --quick    # a shorter subset, where the bench has one
    python -m bench.NAME --help

Each writes ``bench/results/NAME{,_quick}.{md,json}`` (and figures in ``bench/results/figures/``); the
``.md`` says the command that produced it. ``bench.harness``, ``bench.paper_truth`` and
``bench.stub_truth`` are the libraries the benches (and some tests) share, ``bench._common`` their
command line and where results go.
"""
