"""dclpp-dist: a distributed actor-learner trainer for DCLP++ navigation policies."""

__version__ = "0.1.0"
