# Feedback-Ctrl at gain K = 20 N per unit relative mass deviation (paper Fig. 4: five gains).
name: feedback_ctrl
label: feedback_ctrl_k20
base_force: 4.0
gain: 20.0
