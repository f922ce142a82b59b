# The Shadow Hand as simulated by envs.shadow_hand (gymnasium-robotics' model, wrist locked:
# the arm's wrist pose is the base pose). The joint order is the driver's (the sim's qpos order).
name: shadow
mjcf: builtin:shadow_scene     # generated from the installed assets; or a path to an .xml
root: "robot0:hand mount"      # the body whose world pose the driver reports as the base pose
fingertips: ["robot0:thdistal", "robot0:ffdistal", "robot0:mfdistal"]   # tactile array order
joints: ["robot0:FFJ3", "robot0:FFJ2", "robot0:FFJ1", "robot0:FFJ0",
         "robot0:MFJ3", "robot0:MFJ2", "robot0:MFJ1", "robot0:MFJ0",
         "robot0:RFJ3", "robot0:RFJ2", "robot0:RFJ1", "robot0:RFJ0",
         "robot0:LFJ4", "robot0:LFJ3", "robot0:LFJ2", "robot0:LFJ1", "robot0:LFJ0",
         "robot0:THJ4", "robot0:THJ3", "robot0:THJ2", "robot0:THJ1", "robot0:THJ0"]
