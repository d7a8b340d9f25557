"""Optimized LAWER with Gaussian and adaptive Extra-Trees kernels (pure) and the learner node.

The pure library (no rclpy; scikit-learn only for fitting trees):

* :mod:`mt_learner.data` -- ``TemplateData`` (H^p) and ``TemplateSpec``.
* :mod:`mt_learner.config` -- ``LearnerConfig`` (defaults and departures from the paper).
* :mod:`mt_learner.kernels` -- Gaussian and adaptive tree kernels (Eq. 5).
* :mod:`mt_learner.lwr` -- ridge-regularised locally weighted linear regression.
* :mod:`mt_learner.weights` -- goodness weights: tau-LAWER and Eq. 8/9.
* :mod:`mt_learner.lawer` -- LAWER for one template (V, u, u_exp, fallbacks).
* :mod:`mt_learner.fqi` -- SMDP fitted Q-iteration over templates (Eq. 4).
* :mod:`mt_learner.policy` -- the evaluable, serialisable policy.
* :mod:`mt_learner.learning` -- ``learn(...)``, one learner update.
* :mod:`mt_learner.batch_step` -- ``BatchLearner``: a run folder's data log, one update per
  complete batch, its policy files and learning curve (the learner node and the pure loop).
* :mod:`mt_learner.message_checks` -- why a Transition or EpisodeSummary is refused.

``from mt_learner import learn, Policy, TemplateData, TemplateSpec, LearnerConfig`` works;
the names are imported lazily so that ``import mt_learner.policy`` (the executor's need)
stays light.
"""

_EXPORTS = {'learn': 'learning', 'Policy': 'policy', 'TemplateData': 'data',
            'TemplateSpec': 'data', 'LearnerConfig': 'config'}

__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        import importlib
        return getattr(importlib.import_module(f'{__name__}.{_EXPORTS[name]}'), name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
