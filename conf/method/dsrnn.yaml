# DS-RNN: policy dsrnn, predictor none (crowdrl.methods); trains budget_factor x the
# preset's env-steps (paper: 2e7 for DS-RNN, 1e7 for the others)
name: dsrnn
