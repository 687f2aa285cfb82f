"""The parts of ``diar-eval`` (:mod:`diar_sim.evaluate`, its command line): episodes and their
seeds, the runner against a server, scores and the text report."""
