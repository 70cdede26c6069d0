"""The edge side: model loading and contract check, smoother, alert policy, real-time loop.

Nothing here imports torch.
"""
