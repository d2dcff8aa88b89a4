"""
Bag replay analysis behind ``ebac_analyze``: streaming, bounded memory, core functions only.

A bag is read chunk by chunk (:func:`ebac_ros.bag.iter_batches`); every chunk is decoded with the
bag layer's vectorised decoders and fed to small stateful stages whose memory does not grow with
the bag:

* :mod:`~ebac_ros.tools.analysis.windows`: pairing of controller states with joint states, and
  monitor messages with both, by header stamp, in windows of a fixed number of samples;
* :mod:`~ebac_ros.tools.analysis.segments`: reference steps and one bounded buffer per step
  segment (at most ``max_segment_s`` of samples);
* :mod:`~ebac_ros.tools.analysis.parameters`: the nodes' parameters from ``/parameter_events``
  (declared and changed), with the preset as fallback;
* :mod:`~ebac_ros.tools.analysis.checks`: the monitor's poles recomputed with
  :func:`ebac_ros.core.analyze_poles` and compared on the fly;
* :mod:`~ebac_ros.tools.analysis.traces`: figure traces decimated to a fixed budget.

:mod:`~ebac_ros.tools.analysis.analyzer` runs them over one bag; :mod:`~ebac_ros.tools.analysis.
output` writes ``report.md``/``report.json`` and the comparison of several bags.
"""
