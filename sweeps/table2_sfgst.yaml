# Extra row of Table II: GST with crowdrl's own SF-trained weights (method.gst_weights=sf, run
# name gst+sfgst-...) x {TGRF, liu} x SF x 3 seeds, into Table II's folder.
#   python -m crowdrl.run -m --config-dir sweeps --config-name table2_sfgst
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: table2
results_dir: results/paper_${train.name}

hydra:
  sweeper:
    params:
      method: gst
      method.gst_weights: sf
      reward: tgrf,liu
      humans: sf
      seed: 0,1,2
