# Feedback-Ctrl at gain K = 5 N per unit relative mass deviation (paper Fig. 4: five gains).
name: feedback_ctrl
label: feedback_ctrl_k5
base_force: 4.0
gain: 5.0
