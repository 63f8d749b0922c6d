# @package _global_
# A longer training study on the default collection (about 15 min of training per question on two CPU cores,
# more with the closed loop): `dvc exp run -S experiment=study`.
train:
  steps: 2500
evaluate:
  closed_loop:
    conditions:
      new_layouts: {trials: 30}
      held_out_object: {trials: 30}
