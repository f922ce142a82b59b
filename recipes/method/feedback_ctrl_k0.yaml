# Feedback-Ctrl at gain K = 0 N per unit relative mass deviation (paper Fig. 4: five gains).
name: feedback_ctrl
label: feedback_ctrl_k0
base_force: 4.0
gain: 0.0
