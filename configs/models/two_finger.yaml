# The paper's two-finger hand-like object (digest §4.1, Fig. 7) with the Table 1 constraints.
# Angles in degrees, lengths in pixels. The lengths given here are the *rough* shape: the
# initial estimate the tracker refines. Each finger: abduction (joint 0, about the palm normal)
# then three flexion joints (about the finger's x axis), each followed by a link along +y.
name: two_finger
description: Two-finger hand of the paper's synthetic experiment (Fig. 7, Table 1).
palm:
  width: 64        # rw
  height: 72       # rh
  thickness: 20    # rd
  outline:         # palm contour lines, observed as (alpha, rho), oriented wrist -> fingers
    - {name: left,  from: ["-0.5 rw", 0, 0], to: ["-0.5 rw", rh, 0]}
    - {name: right, from: ["0.5 rw", 0, 0],  to: ["0.5 rw", rh, 0]}
fingers:
  - name: "1"
    base: ["-0.25 rw", rh, 0]
    joints:
      - {axis: [0, 0, 1], limits: [-20, 0]}                                              # theta10
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 63, thickness: 16, range: [55, 70]}}  # theta11, r11
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 43, thickness: 15, range: [30, 50]}}  # theta12, r12
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 37.5, thickness: 14, range: [25, 50]}}  # theta13, r13
  - name: "2"
    base: ["0.25 rw", rh, 0]
    joints:
      - {axis: [0, 0, 1], limits: [0, 20]}
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 61, thickness: 16, range: [55, 70]}}
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 41, thickness: 15, range: [30, 50]}}
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 35.5, thickness: 14, range: [25, 50]}}
constraints:       # Table 1 relations (ranges come from the joint limits and link ranges above)
  - "|theta12 - theta13| <= 10"
  - "|theta22 - theta23| <= 10"
  - "|theta11 - theta21| <= 35"
  - "0 <= r11 - r12 <= 30"
  - "0 <= r21 - r22 <= 30"
  - "|r12 - r13| <= 10"
  - "|r22 - r23| <= 10"
  - "|r11 - r21| <= 5"
  - "|r12 - r22| <= 5"
  - "|r13 - r23| <= 5"
