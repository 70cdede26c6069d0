"""The torch side of deployment: checkpoint -> ONNX with its contract, parity, quantisation.

With training, the only code that imports torch.
"""
