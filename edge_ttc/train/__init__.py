"""The torch side: model, training loop, evaluation, classical baseline, ablations.

Imported only by training, evaluation and export; the edge runtime never needs it.
"""
