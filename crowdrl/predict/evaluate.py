"""Renamed: the predictors' ADE / FDE evaluation is `crowdrl.predict.accuracy`."""

raise ImportError("crowdrl.predict.evaluate is now crowdrl.predict.accuracy "
                  "(python -m crowdrl.predict.accuracy)")
