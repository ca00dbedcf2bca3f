# Marker map of the "VL full body + hands" marker set (92 markers), the set of the synthetic
# example recordings (`violin-synth --markers c3d`). Every marker is described in
# docs/importer.md, "The shipped marker set". Body labels follow Vicon Plug-in Gait where it has the
# landmark (LASI, C7, LKNE, LWRA, ...); medial markers, spine pairs, clavicle heads, the hand-back
# and digit markers and the instrument markers are additions.
#
# Offsets are metres in the axes of the frame named (x to the performer's right, y forward, z up
# for pelvis, thorax and feet; z out of the back of the hand for the hands). Adapt them to your
# lab's placement: measure each on a static trial or take them from your model's documentation.
name: vl_fullbody_hands
description: full body (Plug-in Gait-style labels, medial markers, spine pairs) + 23 markers per hand + 5 violin + 4 bow
units: null   # C3D and TRC files declare their units; set this for files that do not
up: null      # C3D declares its up axis (POINT:Y_SCREEN); TRC does not: set it here or pass --up
forward: null # the file axis the performer faces; null: detected from the pelvis (or pass --forward)
residual_threshold_mm: 4.0

frames:
  pelvis:
    origin: [LASI, RASI, LPSI, RPSI]
    primary: {axis: x, from: [LASI], to: [RASI]}
    secondary: {axis: y, from: [LPSI, RPSI], to: [LASI, RASI]}
  thorax:
    origin: [C7, CLAV, T6, STRN]
    primary: {axis: x, from: [LCLV], to: [RCLV]}
    secondary: {axis: z, from: [T6, STRN], to: [C7, CLAV]}
  # The head band is a rigid cluster: fitted each frame, so one occluded band marker costs nothing.
  # Positions in the head frame (origin at the head joint, z up through the head top).
  head:
    cluster:
      LFHD: [-0.070, 0.085, 0.0]
      RFHD: [0.070, 0.085, 0.0]
      LBHD: [-0.070, -0.085, 0.0]
      RBHD: [0.070, -0.085, 0.0]
  l_foot:
    origin: [LANK, LMED]
    primary: {axis: x, from: [LANK], to: [LMED]}
    secondary: {axis: y, from: [LHEE], to: [LTOE]}
  r_foot:
    origin: [RANK, RMED]
    primary: {axis: x, from: [RMED], to: [RANK]}
    secondary: {axis: y, from: [RHEE], to: [RTOE]}
  # Hands: x from the wrist to the back of the hand; y toward the little finger on the left hand and
  # toward the thumb on the right, so that z points out of the back of either hand.
  l_hand:
    origin: [LHB]
    primary: {axis: x, from: [LWRA, LWRB], to: [LHB]}
    secondary: {axis: y, from: [LWRA], to: [LWRB]}
  r_hand:
    origin: [RHB]
    primary: {axis: x, from: [RWRA, RWRB], to: [RHB]}
    secondary: {axis: y, from: [RWRB], to: [RWRA]}

joints:
  # Joint centres inside the body: an offset from a bony-landmark marker.
  pelvis: {offset: [0.0, 0.115, -0.020], frame: pelvis, from: [SACR]}
  l_hip: {offset: [0.034, -0.046, -0.072], frame: pelvis, from: [LASI]}
  r_hip: {offset: [-0.034, -0.046, -0.072], frame: pelvis, from: [RASI]}
  neck: {offset: [0.0, 0.065, 0.0], frame: thorax, from: [C7]}
  l_clavicle: {offset: [0.010, -0.012, -0.010], frame: thorax, from: [LCLV]}
  r_clavicle: {offset: [-0.010, -0.012, -0.010], frame: thorax, from: [RCLV]}
  l_shoulder: {offset: [0.0, 0.0, -0.045], frame: thorax, from: [LSHO]}
  r_shoulder: {offset: [0.0, 0.0, -0.045], frame: thorax, from: [RSHO]}
  head: {offset: [0.0, 0.0, 0.0], frame: head}
  head_top: {offset: [0.0, 0.0, 0.150], frame: head}
  l_heel: {offset: [0.0, 0.012, -0.010], frame: l_foot, from: [LHEE]}
  r_heel: {offset: [0.0, 0.012, -0.010], frame: r_foot, from: [RHEE]}
  l_toe: {offset: [0.0, 0.0, -0.010], frame: l_foot, from: [LTOE]}
  r_toe: {offset: [0.0, 0.0, -0.010], frame: r_foot, from: [RTOE]}
  # Joints between markers on opposite sides: their mean.
  spine1: {mean: [L3, ABD]}
  spine2: {mean: [T12, XIPH]}
  spine3: {mean: [T6, STRN]}
  l_knee: {mean: [LKNE, LKNM]}
  r_knee: {mean: [RKNE, RKNM]}
  l_ankle: {mean: [LANK, LMED]}
  r_ankle: {mean: [RANK, RMED]}
  l_elbow: {mean: [LELB, LELM]}
  r_elbow: {mean: [RELB, RELM]}
  l_wrist: {mean: [LWRA, LWRB]}
  r_wrist: {mean: [RWRA, RWRB]}
  # Hands. The hand-back point is a skin marker; the palm points are offsets from it, measured on
  # the synthetic performer's hands (the right hand flexes a little on the bow, about 1 mm).
  l_hand_back: {mean: [LHB]}
  r_hand_back: {mean: [RHB]}
  l_palm_index_base: {offset: [-0.0264, -0.0068, -0.0161], frame: l_hand}
  l_palm_little_base: {offset: [-0.0295, 0.0043, -0.0161], frame: l_hand}
  l_palm_centre: {offset: [-0.0073, -0.0020, -0.0290], frame: l_hand}
  r_palm_index_base: {offset: [0.0043, -0.0051, -0.0045], frame: r_hand}
  r_palm_little_base: {offset: [-0.0027, -0.0153, -0.0045], frame: r_hand}
  r_palm_centre: {offset: [0.0225, -0.0181, -0.0081], frame: r_hand}
  # Digits: one marker on the back of each joint, base to tip; the joint is `depth` toward the palm.
  l_thumb_cmc: {digit: [LTH1, LTH2, LTH3, LTH4], at: LTH1, depth: 0.0085, dorsal: l_hand}
  l_thumb_mcp: {digit: [LTH1, LTH2, LTH3, LTH4], at: LTH2, depth: 0.0085, dorsal: l_hand}
  l_thumb_ip: {digit: [LTH1, LTH2, LTH3, LTH4], at: LTH3, depth: 0.0085, dorsal: l_hand}
  l_thumb_tip: {digit: [LTH1, LTH2, LTH3, LTH4], at: LTH4, depth: 0.0085, dorsal: l_hand}
  l_index_mcp: {digit: [LIN1, LIN2, LIN3, LIN4], at: LIN1, depth: 0.0075, dorsal: l_hand}
  l_index_pip: {digit: [LIN1, LIN2, LIN3, LIN4], at: LIN2, depth: 0.0075, dorsal: l_hand}
  l_index_dip: {digit: [LIN1, LIN2, LIN3, LIN4], at: LIN3, depth: 0.0075, dorsal: l_hand}
  l_index_tip: {digit: [LIN1, LIN2, LIN3, LIN4], at: LIN4, depth: 0.0075, dorsal: l_hand}
  l_middle_mcp: {digit: [LMI1, LMI2, LMI3, LMI4], at: LMI1, depth: 0.0075, dorsal: l_hand}
  l_middle_pip: {digit: [LMI1, LMI2, LMI3, LMI4], at: LMI2, depth: 0.0075, dorsal: l_hand}
  l_middle_dip: {digit: [LMI1, LMI2, LMI3, LMI4], at: LMI3, depth: 0.0075, dorsal: l_hand}
  l_middle_tip: {digit: [LMI1, LMI2, LMI3, LMI4], at: LMI4, depth: 0.0075, dorsal: l_hand}
  l_ring_mcp: {digit: [LRI1, LRI2, LRI3, LRI4], at: LRI1, depth: 0.0075, dorsal: l_hand}
  l_ring_pip: {digit: [LRI1, LRI2, LRI3, LRI4], at: LRI2, depth: 0.0075, dorsal: l_hand}
  l_ring_dip: {digit: [LRI1, LRI2, LRI3, LRI4], at: LRI3, depth: 0.0075, dorsal: l_hand}
  l_ring_tip: {digit: [LRI1, LRI2, LRI3, LRI4], at: LRI4, depth: 0.0075, dorsal: l_hand}
  l_little_mcp: {digit: [LLI1, LLI2, LLI3, LLI4], at: LLI1, depth: 0.007, dorsal: l_hand}
  l_little_pip: {digit: [LLI1, LLI2, LLI3, LLI4], at: LLI2, depth: 0.007, dorsal: l_hand}
  l_little_dip: {digit: [LLI1, LLI2, LLI3, LLI4], at: LLI3, depth: 0.007, dorsal: l_hand}
  l_little_tip: {digit: [LLI1, LLI2, LLI3, LLI4], at: LLI4, depth: 0.007, dorsal: l_hand}
  r_thumb_cmc: {digit: [RTH1, RTH2, RTH3, RTH4], at: RTH1, depth: 0.0085, dorsal: r_hand}
  r_thumb_mcp: {digit: [RTH1, RTH2, RTH3, RTH4], at: RTH2, depth: 0.0085, dorsal: r_hand}
  r_thumb_ip: {digit: [RTH1, RTH2, RTH3, RTH4], at: RTH3, depth: 0.0085, dorsal: r_hand}
  r_thumb_tip: {digit: [RTH1, RTH2, RTH3, RTH4], at: RTH4, depth: 0.0085, dorsal: r_hand}
  r_index_mcp: {digit: [RIN1, RIN2, RIN3, RIN4], at: RIN1, depth: 0.0075, dorsal: r_hand}
  r_index_pip: {digit: [RIN1, RIN2, RIN3, RIN4], at: RIN2, depth: 0.0075, dorsal: r_hand}
  r_index_dip: {digit: [RIN1, RIN2, RIN3, RIN4], at: RIN3, depth: 0.0075, dorsal: r_hand}
  r_index_tip: {digit: [RIN1, RIN2, RIN3, RIN4], at: RIN4, depth: 0.0075, dorsal: r_hand}
  r_middle_mcp: {digit: [RMI1, RMI2, RMI3, RMI4], at: RMI1, depth: 0.0075, dorsal: r_hand}
  r_middle_pip: {digit: [RMI1, RMI2, RMI3, RMI4], at: RMI2, depth: 0.0075, dorsal: r_hand}
  r_middle_dip: {digit: [RMI1, RMI2, RMI3, RMI4], at: RMI3, depth: 0.0075, dorsal: r_hand}
  r_middle_tip: {digit: [RMI1, RMI2, RMI3, RMI4], at: RMI4, depth: 0.0075, dorsal: r_hand}
  r_ring_mcp: {digit: [RRI1, RRI2, RRI3, RRI4], at: RRI1, depth: 0.0075, dorsal: r_hand}
  r_ring_pip: {digit: [RRI1, RRI2, RRI3, RRI4], at: RRI2, depth: 0.0075, dorsal: r_hand}
  r_ring_dip: {digit: [RRI1, RRI2, RRI3, RRI4], at: RRI3, depth: 0.0075, dorsal: r_hand}
  r_ring_tip: {digit: [RRI1, RRI2, RRI3, RRI4], at: RRI4, depth: 0.0075, dorsal: r_hand}
  r_little_mcp: {digit: [RLI1, RLI2, RLI3, RLI4], at: RLI1, depth: 0.007, dorsal: r_hand}
  r_little_pip: {digit: [RLI1, RLI2, RLI3, RLI4], at: RLI2, depth: 0.007, dorsal: r_hand}
  r_little_dip: {digit: [RLI1, RLI2, RLI3, RLI4], at: RLI3, depth: 0.007, dorsal: r_hand}
  r_little_tip: {digit: [RLI1, RLI2, RLI3, RLI4], at: RLI4, depth: 0.007, dorsal: r_hand}

# The instruments: marker positions in the violin and bow frames of instrument.py (metres). A static
# trial (--static) calibrates the templates from the landmarks instead.
rigid:
  violin:
    # scroll, upper bout G side, upper bout E side, lower bout E side, end button
    template:
      VSCR: [0.392, 0, -0.012]
      VUBG: [0.11, 0.086, -0.03]
      VUBE: [0.11, -0.086, -0.03]
      VLBE: [-0.08, -0.103, -0.03]
      VEND: [-0.168, 0, -0.048]
    # static trial only: bridge-top centre (the origin), nut centre, G and E ends of the bridge top
    landmarks:
      VCBR: [0, 0, 0]
      VCNT: [0.328, 0, -0.02]
      VCBG: [0, 0.01725, -0.0015]
      VCBE: [0, -0.01725, -0.0015]
  bow:
    # end of the screw button, stick middle, stick near the tip, a 45 mm rod under the frog's outer face
    template:
      BBUT: [-0.045, 0, 0.018]
      BSTM: [0.3, 0, 0.019]
      BSTT: [0.66, 0, 0.014]
      BFRG: [0.012, -0.032, -0.032]
    # static trial only: hair at the frog (the origin), hair at the tip, stick over the frog
    landmarks:
      BCHF: [0, 0, 0]
      BCHT: [0.65, 0, 0]
      BCSF: [0, 0, 0.018]

# Optional sync event: a clapperboard with a marker on each arm. When a file has both, their
# meeting is matched with the clap in the audio (see docs/importer.md, "Clocks").
sync:
  clap: [CLAP, CLAPB]
