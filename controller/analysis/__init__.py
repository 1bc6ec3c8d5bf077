"""Offline analysis of run folders: the throughput and fuel report (:mod:`~controller.analysis.report`),
the paper's section 5 study (:mod:`~controller.analysis.paper`), the stress sweep and the
simulation benchmark (:mod:`~controller.analysis.simbench`)."""
