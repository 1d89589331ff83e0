"""Renamed: the scripts that draw docs/'s figures are `crowdrl.docfigures`."""

raise ImportError("crowdrl.docs is now crowdrl.docfigures (python -m crowdrl.docfigures.figures, "
                  "python -m crowdrl.docfigures.training_curve)")
