# BVH map of the Mixamo rig (Adobe Mixamo characters exported to BVH), a common skeleton with hands:
# joint names with the "mixamorig:" prefix (a name without it is found too), centimetres, y up, the
# character facing +z. Mixamo has no heels and no palm points: they are blends of its joints
# (the heel extrapolates the foot backwards; palm centre and hand back coincide, the rig has no
# palm normal), approximate to a centimetre.
kind: bvh
name: bvh_mixamo
description: the Mixamo rig with hands (mixamorig:Hips ... LeftHandPinky4), centimetres, y up
units: cm
up: +y
forward: +z
prefix: "mixamorig:"
joints:
  pelvis: Hips
  spine1: Spine
  spine2: Spine1
  spine3: Spine2
  neck: Neck
  head: Head
  head_top: HeadTop_End
  l_hip: LeftUpLeg
  l_knee: LeftLeg
  l_ankle: LeftFoot
  l_heel: {blend: {LeftFoot: 1.25, LeftToeBase: -0.25}}
  l_toe: LeftToeBase
  l_clavicle: LeftShoulder
  l_shoulder: LeftArm
  l_elbow: LeftForeArm
  l_wrist: LeftHand
  r_hip: RightUpLeg
  r_knee: RightLeg
  r_ankle: RightFoot
  r_heel: {blend: {RightFoot: 1.25, RightToeBase: -0.25}}
  r_toe: RightToeBase
  r_clavicle: RightShoulder
  r_shoulder: RightArm
  r_elbow: RightForeArm
  r_wrist: RightHand
  l_thumb_cmc: LeftHandThumb1
  l_thumb_mcp: LeftHandThumb2
  l_thumb_ip: LeftHandThumb3
  l_thumb_tip: LeftHandThumb4
  l_index_mcp: LeftHandIndex1
  l_index_pip: LeftHandIndex2
  l_index_dip: LeftHandIndex3
  l_index_tip: LeftHandIndex4
  l_middle_mcp: LeftHandMiddle1
  l_middle_pip: LeftHandMiddle2
  l_middle_dip: LeftHandMiddle3
  l_middle_tip: LeftHandMiddle4
  l_ring_mcp: LeftHandRing1
  l_ring_pip: LeftHandRing2
  l_ring_dip: LeftHandRing3
  l_ring_tip: LeftHandRing4
  l_little_mcp: LeftHandPinky1
  l_little_pip: LeftHandPinky2
  l_little_dip: LeftHandPinky3
  l_little_tip: LeftHandPinky4
  l_palm_index_base: {blend: {LeftHand: 0.78, LeftHandIndex1: 0.22}}
  l_palm_little_base: {blend: {LeftHand: 0.78, LeftHandPinky1: 0.22}}
  l_palm_centre: {blend: {LeftHand: 0.5, LeftHandMiddle1: 0.25, LeftHandRing1: 0.25}}
  l_hand_back: {blend: {LeftHand: 0.5, LeftHandMiddle1: 0.25, LeftHandRing1: 0.25}}
  r_thumb_cmc: RightHandThumb1
  r_thumb_mcp: RightHandThumb2
  r_thumb_ip: RightHandThumb3
  r_thumb_tip: RightHandThumb4
  r_index_mcp: RightHandIndex1
  r_index_pip: RightHandIndex2
  r_index_dip: RightHandIndex3
  r_index_tip: RightHandIndex4
  r_middle_mcp: RightHandMiddle1
  r_middle_pip: RightHandMiddle2
  r_middle_dip: RightHandMiddle3
  r_middle_tip: RightHandMiddle4
  r_ring_mcp: RightHandRing1
  r_ring_pip: RightHandRing2
  r_ring_dip: RightHandRing3
  r_ring_tip: RightHandRing4
  r_little_mcp: RightHandPinky1
  r_little_pip: RightHandPinky2
  r_little_dip: RightHandPinky3
  r_little_tip: RightHandPinky4
  r_palm_index_base: {blend: {RightHand: 0.78, RightHandIndex1: 0.22}}
  r_palm_little_base: {blend: {RightHand: 0.78, RightHandPinky1: 0.22}}
  r_palm_centre: {blend: {RightHand: 0.5, RightHandMiddle1: 0.25, RightHandRing1: 0.25}}
  r_hand_back: {blend: {RightHand: 0.5, RightHandMiddle1: 0.25, RightHandRing1: 0.25}}
