"""The command line's families, one module each: its flags and a few lines per command that call
the library (:mod:`racer5.api` and the layers). :mod:`racer5.cli` assembles them in this order.

============ ================================================ ==========================
module       commands                                         calls
============ ================================================ ==========================
``sweep``    ``sweep``, ``merge``                             :func:`racer5.api.sweep`
``logs``     ``info``, ``export``, ``import``, ``export-mcap`` racer5.acquisition
``replay``   ``replay``, ``view``                             racer5.acquisition.replay
``learning`` ``train``, ``export-model``, ``predict``          :func:`racer5.api.train_model`,
                                                              :func:`racer5.api.predict_log`
``tuning``   ``tune``                                         :func:`racer5.api.tune_model`
``identify`` ``identify``                                    :func:`racer5.api.identify`
``groups``   ``groups``                                      :func:`racer5.learn.groups.propose_groups`
``compare``  ``compare``, ``demo``                            :func:`racer5.api.compare_models`,
                                                              :func:`racer5.demo.run_demo`
``study``    ``study``                                        :func:`racer5.api.study`
``adapt``    ``adapt``                                        :func:`racer5.api.adapt`
``detect``   ``detect``                                       :func:`racer5.api.detect`
============ ================================================ ==========================

The options every command shares (``--force``, ``--json``, ``--quiet``, ``--config``, ``--out``
and its output guard) are declared once, in :mod:`racer5.commands.common`.
"""

from racer5.commands import adapt, compare, detect, groups, identify, learning, logs, replay, study, sweep, tuning

FAMILIES = (sweep, logs, replay, learning, identify, groups, tuning, compare, study, adapt, detect)
