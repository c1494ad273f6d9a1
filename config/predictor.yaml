# s2l_predictor: S2L-Net inference (see s2l_slam/nodes/predictor_node.py, PredictorConfig)
s2l_predictor:
  ros__parameters:
    model: ''
    confidence_threshold: 0.95
    diagnostics_every: 50
    threads: 1
    precision: auto  # auto: bfloat16 where the CPU has it natively, else float32
