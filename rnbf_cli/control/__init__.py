"""The controller side: the shifted unicycle, the CBF-QP safety filter and its offline check."""
