# Feedback-Ctrl at gain K = 40 N per unit relative mass deviation (paper Fig. 4: five gains).
name: feedback_ctrl
label: feedback_ctrl_k40
base_force: 4.0
gain: 40.0
