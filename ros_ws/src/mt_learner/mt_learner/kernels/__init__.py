"""State-similarity kernels w_i(s) between the support states s_i and query states s.

Both kernels work on scaled states z = s / state_scale, return sparse CSR matrices
(queries x support) and include w_ii = 1 in their Gram matrix.

* :class:`GaussianKernel` -- w_i(s) = exp(-|z_i - z|^2) (paper section 3.2), sparse through a
  k-d tree neighbour search with a weight cutoff.
* :class:`ExtraTreesKernel` -- the adaptive kernel of section 4.1 (Eq. 5): fraction of
  Extra-Trees in which two states share a leaf. Fitting needs scikit-learn; evaluating a
  fitted kernel (:class:`TreeKernel`, :class:`TreeEnsemble`) needs numpy and scipy only.
"""
from .gaussian import GaussianKernel
from .tree import ExtraTreesKernel, TreeEnsemble, TreeKernel

__all__ = ['GaussianKernel', 'ExtraTreesKernel', 'TreeEnsemble', 'TreeKernel']
