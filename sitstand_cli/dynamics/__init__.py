"""Inverse dynamics and the batched activation QP.
"""
