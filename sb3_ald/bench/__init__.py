"""The benchmark harness: ``python -m sb3_ald.bench``'s measurements, which no product module imports.

- :mod:`sb3_ald.bench.cli`: the command line (one subcommand per measurement) and its printed tables;
- :mod:`sb3_ald.bench.throughput`: ``actor``, ``learner``, ``distill``, ``envs`` and ``pool``, the
  system's performance figures;
- :mod:`sb3_ald.bench.startup`: ``startup``, what building a model from an env id costs;
- :mod:`sb3_ald.bench.soak`: ``soak``, ALD while its actors are killed, with checkpoints and a resume;
- :mod:`sb3_ald.bench.external`: ``external``, ALD, VMPO-LSTM and RecurrentPPO on public memory benchmarks.
"""
