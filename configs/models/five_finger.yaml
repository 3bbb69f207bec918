# A five-finger hand built like two_finger, plus a thumb. Keypoints follow the 21-landmark order
# of MediaPipe Hands: wrist, then thumb, index, middle, ring, little, each from base to tip.
# Angles in degrees, lengths in pixels; lengths are the rough default shape.
name: five_finger
description: Five-finger hand (thumb + four fingers), MediaPipe Hands keypoint order.
wrist_keypoint: wrist
palm:
  width: 64
  height: 70
  thickness: 20
  ranges: {rw: [45, 85], rh: [50, 90], rd: [12, 30]}
  outline:
    - {name: left,  from: ["-0.5 rw", "0.3 rh", 0], to: ["-0.5 rw", rh, 0]}
    - {name: right, from: ["0.5 rw", 0, 0],  to: ["0.5 rw", rh, 0]}
fingers:
  - name: "1"                       # thumb: base near the wrist, its frame turned outwards
    base: ["-0.35 rw", "0.2 rh", "0.25 rd"]
    rotation: [0, -40, 45]
    keypoints: [thumb_cmc, thumb_mcp, thumb_ip, thumb_tip]
    joints:
      - {axis: [0, 0, 1], limits: [-15, 35]}
      - {axis: [1, 0, 0], limits: [0, 60], link: {length: 40, thickness: 18, range: [30, 55]}}
      - {axis: [1, 0, 0], limits: [0, 70], link: {length: 32, thickness: 16, range: [22, 45]}}
      - {axis: [1, 0, 0], limits: [0, 80], link: {length: 28, thickness: 15, range: [18, 40]}}
  - name: "2"
    base: ["-0.375 rw", rh, 0]
    keypoints: [index_finger_mcp, index_finger_pip, index_finger_dip, index_finger_tip]
    joints:
      - {axis: [0, 0, 1], limits: [-15, 10]}
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 42, thickness: 15, range: [32, 55]}}
      - {axis: [1, 0, 0], limits: [0, 100], link: {length: 26, thickness: 14, range: [18, 36]}}
      - {axis: [1, 0, 0], limits: [0, 80], link: {length: 22, thickness: 13, range: [15, 30]}}
  - name: "3"
    base: ["-0.125 rw", rh, 0]
    keypoints: [middle_finger_mcp, middle_finger_pip, middle_finger_dip, middle_finger_tip]
    joints:
      - {axis: [0, 0, 1], limits: [-10, 10]}
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 46, thickness: 15, range: [35, 60]}}
      - {axis: [1, 0, 0], limits: [0, 100], link: {length: 29, thickness: 14, range: [20, 40]}}
      - {axis: [1, 0, 0], limits: [0, 80], link: {length: 24, thickness: 13, range: [16, 32]}}
  - name: "4"
    base: ["0.125 rw", rh, 0]
    keypoints: [ring_finger_mcp, ring_finger_pip, ring_finger_dip, ring_finger_tip]
    joints:
      - {axis: [0, 0, 1], limits: [-10, 15]}
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 43, thickness: 14, range: [32, 56]}}
      - {axis: [1, 0, 0], limits: [0, 100], link: {length: 27, thickness: 13, range: [18, 38]}}
      - {axis: [1, 0, 0], limits: [0, 80], link: {length: 23, thickness: 12, range: [15, 31]}}
  - name: "5"
    base: ["0.375 rw", "0.95 rh", 0]
    keypoints: [pinky_mcp, pinky_pip, pinky_dip, pinky_tip]
    joints:
      - {axis: [0, 0, 1], limits: [-5, 25]}
      - {axis: [1, 0, 0], limits: [0, 90], link: {length: 34, thickness: 13, range: [25, 45]}}
      - {axis: [1, 0, 0], limits: [0, 100], link: {length: 20, thickness: 12, range: [14, 30]}}
      - {axis: [1, 0, 0], limits: [0, 80], link: {length: 19, thickness: 11, range: [12, 27]}}
constraints:
  # distal and middle flexion move together (the tendon coupling of real fingers)
  - "|theta22 - theta23| <= 25"
  - "|theta32 - theta33| <= 25"
  - "|theta42 - theta43| <= 25"
  - "|theta52 - theta53| <= 25"
  # neighbouring fingers cannot splay or curl too far apart
  - "|theta31 - theta41| <= 50"
  - "|theta41 - theta51| <= 50"
  - "|theta20 - theta30| <= 20"
  # phalanx proportions
  - "0 <= r21 - r22 <= 30"
  - "0 <= r31 - r32 <= 30"
  - "0 <= r41 - r42 <= 30"
  - "0 <= r51 - r52 <= 25"
  - "0 <= r31 - r21 <= 12"
  - "0 <= r31 - r41 <= 12"
  - "0 <= r41 - r51 <= 15"
