"""lipsync: timed phonemes in, articulatory trajectories, gestural boundaries and talking faces out.

The science follows Bailly, Govokhina, Elisei & Breton (2009), "Lip-synching using speaker-specific
articulation, shape and appearance models": a control model (PHMM trajectory formation), a shape
model (guided PCA of fleshpoints) and an appearance model (texture regressed on the same parameters).

Nothing heavy is imported here: import the subpackage you need.
"""

__version__ = "0.1.0"
