# Baseline (Feedback-Ctrl): F* = F0 + K |m~ - m_ref| / m_ref, no learning.
name: feedback_ctrl
base_force: 4.0
gain: 10.0
