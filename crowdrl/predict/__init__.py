"""Trajectory predictors: the registry and none / const_vel / truth (`crowdrl.predict.base`),
GST (`gst` the network, `gst_predictor` the env's, registered as ``gst`` when the package
loads), and the offline GST pipeline (`collect`, `train_gst`, `accuracy`)."""

import crowdrl.predict.gst_predictor  # noqa: F401  (registers "gst")
