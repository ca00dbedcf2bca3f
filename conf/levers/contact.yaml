# @package _global_
# A research arm (docs/guided.md; ELGAR's HICL and BICL): the contact losses pull the stopping fingertip onto its
# stop point and the bow hair onto the played string, against each take's own guide.
model:
  loss_weights:
    contact: 0.1
    bow_contact: 0.1
