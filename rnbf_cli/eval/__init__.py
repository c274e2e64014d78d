"""Evaluation against ground truth. Ground truth enters the code base only here and in fields/."""
