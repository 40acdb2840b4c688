"""The evaluation protocol, the floor every study verb stands on.

``study`` (tuning / test seeds, the matched random-timing control, summaries and tests), ``host``
(the same study with the Python-loop episode driver), ``stats``, ``runs`` (a run's identity, strict
JSON, resumable output folders), ``options`` (what several verbs' flags share), and the engines verbs
compose: ``sweep`` (the Δ sweep; cp-table runs one per task), ``torcs_sweep`` and ``torcs_report``
(the same on the real TORCS), ``antagonists`` (training and measuring antagonists per budget),
``eps_task`` (one task of the ε table), ``episode_plots`` (pictures of an attacked episode).  Nothing
here imports ``cpjax.studies`` or ``cpjax.cli``.
"""
