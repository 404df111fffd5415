"""Sequence detectors: Gaussian HMMs of nominal executions and a Markov chain over task predicates.

``hmm`` (:mod:`.detector`) learns how the sensor signals of each action
evolve in nominal trials and scores how unlikely the recent observations
are, against progress-dependent statistics of held-out nominal runs.
``predicate_chain`` (:mod:`.predicate_chain`) grounds the task YAML's
expectations into symbolic predicates and flags transitions between
predicate states that nominal runs never (or rarely) made.
"""
