# @package model
# M's loss (models/motion/losses.py): L_pose + λ_ARD·L_ARD, the paper's, with every other term at weight 0.
# Composed into conf/model/m.yaml at the model's own level (model.lambda_ard, model.loss_weights.<term>).
# λ_ARD is 0 until the two-phase callback's switch step (conf/callbacks/m.yaml), then lambda_ard.
lambda_ard: 0.0
# L_ARD's weight per sample: none, or alpha_bar (alpha_bar_t ** ard_gamma: x0_hat is blurry at high noise).
ard_weighting: none
ard_gamma: 1.0
# The loss terms beyond L_pose and λ_ARD·L_ARD, by name, each with its weight (0 = off, the paper's M):
# smoothness losses on x0's first and second differences (motion_velocity, acceleration), the bone-length loss
# (bone), the feet's velocity in the pelvis frame (foot), and the contact losses (contact, bow_contact; ELGAR's
# HICL and BICL) pulling the stopping fingertip onto its stop point and the bow hair onto the played string
# against each take's own guide. conf/levers/ composes them (levers=contact).
loss_weights:
  motion_velocity: 0.0
  acceleration: 0.0
  bone: 0.0
  foot: 0.0
  contact: 0.0
  bow_contact: 0.0
