"""The ``mlp+nns`` learner's defaults: one place for the lead to change them.

The learner trains the paper's MLP (250-100, hardtanh, QAT: the ``mlp`` learner's code path) and a
pruned NNS (the ``nns`` path: ``DEFAULT_PROTOTYPES`` k-means prototypes, ``DEFAULT_K`` neighbours) on
the same training frames and stores both per half with the MLP's weight α in one ``mlp+nns`` model
file (format version 4); the firmware runs both and combines them (:mod:`sparsepose.core.combine`,
docs/learners.md). ``--motion-delta S`` gives the NNS member motion features (the ``nns-motion``
member); the MLP member reads the orientation features only.

Why these defaults, and what they measure on CMU leave one subject out: docs/learners.md
"Combining an MLP and an NNS" and docs/results/beyond-paper.md section 9.
"""

from __future__ import annotations

#: The NNS member's database is pruned to this many k-means prototypes per half.
DEFAULT_PROTOTYPES = 768
#: Neighbours of the NNS member (the pruned-database k of docs/learners.md).
DEFAULT_K = 20
#: The MLP member's weight α (the NNS's is 1 − α): equal weights, fixed beforehand.
DEFAULT_ALPHA = 0.5
