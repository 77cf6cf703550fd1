"""Load tests of the decision service with simulated users (``sdm loadtest``).

- :mod:`loadtests.scenario`: what a run does: its policies, the users' timings, the settings the
  runner hands to Locust (one JSON value in an environment variable);
- :mod:`loadtests.tally`: what every simulated user sent, what the server answered, and the
  oracle's view of every decision (the simulator knows each visitor's expected rewards);
- :mod:`loadtests.locustfile`: the Locust users, bandit visitors and Q-learning sessions, built on
  :mod:`sdm_core.envs` (needs ``locust``: ``pip install '.[loadtest]'`` from the checkout);
- :mod:`loadtests.runner`: start the service (or use ``--host``), create the policies, run Locust
  headless, wait for the default rewards, measure the CPU of each process, write the report;
- :mod:`loadtests.report`: Locust's CSV statistics, regret against the oracle, the lost-reward
  check, ``report.md``, ``report.json`` and the plots.

Only :mod:`loadtests.locustfile` imports Locust, so the rest (and ``sdm_core``) works without it.
"""
