# A 4-finger x 4-DoF fingertip-sensing hand (Allegro-like), written for this project: the
# description a driver for such a hand pairs with. Kinematics only.
name: four_finger
mjcf: four_finger.xml          # relative to this file
root: palm
fingertips: [thumb_distal, index_distal, middle_distal, ring_distal]
joints: [index_j0, index_j1, index_j2, index_j3,
         middle_j0, middle_j1, middle_j2, middle_j3,
         ring_j0, ring_j1, ring_j2, ring_j3,
         thumb_j0, thumb_j1, thumb_j2, thumb_j3]
