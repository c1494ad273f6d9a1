# S2L-Net defaults. The dataclasses are the source of truth; this file mirrors them
# (test/test_net_model.py checks that they agree).
model:  # s2l_slam.net.model.ModelConfig (the "improved" preset; "paper" turns off the last two)
  channels: [16, 24, 32, 48, 64, 96]
  convs_per_level: 2
  range_fold: 4
  skip_connections: true
  no_return_class: true
  input_offset_db: 0.0  # set from the training data
  input_scale_db: 1.0   # set from the training data
loss:  # s2l_slam.net.loss.LossConfig
  smoothing_sigma_bins: 1.0
convert:  # s2l_slam.net.convert.ConvertConfig
  threshold: 0.5
  window_bins: 2
baseline:  # s2l_slam.net.baseline.BaselineConfig
  threshold_db: null  # null: fitted on the evaluated data
train:  # s2l_slam.net.train_config.TrainConfig
  model: improved
  epochs: 30
  batch_size: 32
  lr: 0.002
  weight_decay: 0.0001
  threads: 0  # 0: the machine's cores shared among its processes (LOCAL_WORLD_SIZE under torchrun)
  seed: 0
  validation_fraction: 0.1
  shard_window: 8
  device: auto
  precision: auto  # bfloat16 mixed precision where the CPU or GPU computes it natively
