"""A sweep's SVM trained in a process forked at the start of the run (:class:`ForkedTraining`).

Importing scikit-learn is most of what training costs (about 1 s of CPU; the fit itself
is a tenth of that), and the workers can start no chunk before the SVM is there. So a
sweep that must train (no ``--model``, no model file to resume with, a miss in the
trained-SVM cache) forks a trainer before it loads its own compiled loops: the trainer
imports scikit-learn on one core while this process loads numba's loops and runs the
training data through the filters on the other. It then gets the training set, fits
and sends back the posterior's arrays; this process evaluates them on the held-out set
(the same numbers :func:`svm.evaluate` gives the fitted pipeline: it evaluates the same
arrays) and sends the evaluation. While the chunks run the trainer writes svm.skops and
svm_report.md (claimed and adopted by this process, as a figure's process's files) and
keeps the models in the cache.

The fit and the files are those of training here (:func:`pipeline.train_svm` and
:func:`common.sweep_svm`'s save): the same inputs, functions and seed.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import PumpdiagError
from pumpdiag_cli.io import figurefiles, model_cache, pipes

if TYPE_CHECKING:
    from pumpdiag_cli.experiments.pipeline import ModelSet


def _import_training() -> None:
    """What fitting imports (scikit-learn's estimators of :func:`svm.make_svm`)."""
    import sklearn.calibration
    import sklearn.model_selection
    import sklearn.pipeline
    import sklearn.preprocessing
    import sklearn.svm  # noqa: F401


class ForkedTraining:
    """The SVM of ``model_set`` trained in a child forked now (needs :func:`figurefiles.can_fork`).

    In this process: :meth:`train` (the posterior's arrays and the held-out evaluation),
    then :meth:`save` once the run folder may be written (the child writes svm.skops and
    svm_report.md and stores the cache entry), :meth:`wait` for those files (adopted;
    a PumpdiagError naming the training if the child failed), or :meth:`cancel`.
    """

    def __init__(self, config: Config, model_set: ModelSet, out: Path):
        self.config, self.model_set, self.out = config, model_set, Path(out)
        to_child, self._to_child = os.pipe()
        self._from_child, from_child = os.pipe()
        self.fitted: Any = None
        self.arrays: Any = None
        self.evaluation: Any = None
        #: Called here once the training set is made, as this process begins to wait for the fit.
        self.while_fitting: Callable[[], None] | None = None

        def fit() -> None:   # in the child, at once: import, fit, send the arrays, get the evaluation
            os.close(self._to_child)
            os.close(self._from_child)
            _import_training()
            from pumpdiag_cli.diagnosis import svm

            training, seed = pipes.receive(to_child)
            self.fitted = svm.fit_svm(config, training, random_state=seed)
            self.arrays = svm.posterior_model(self.fitted)
            pipes.send(from_child, self.arrays)
            os.close(from_child)
            import skops.io  # noqa: F401  # while this process evaluates the arrays
            self.evaluation = pipes.receive(to_child)
            os.close(to_child)

        self.job = figurefiles.ForkedJob(self._write, [self.out / name for name in model_cache.FILES],
                                         "training the SVM", prepare=fit, gated=True)
        os.close(to_child)     # this process's ends: it writes the training set and reads the arrays
        os.close(from_child)   # (closed before the workers fork: the child's end of file is the child's)

    def _write(self) -> None:   # in the child, once this process lets it write
        from pumpdiag_cli.commands.common import write_models
        from pumpdiag_cli.diagnosis import svm

        key = self.model_set.key
        write_models(self.out, self.config, {key: self.fitted}, {key: self.model_set}, {key: self.evaluation})
        if isinstance(self.arrays, svm.PosteriorModel):
            model_cache.store(self.config, {key: list(self.model_set.states)}, self.out, {key: self.arrays},
                              {key: self.evaluation})

    def train(self) -> tuple[Any, Any]:
        """(the posterior's arrays, the held-out evaluation), as :func:`pipeline.train_svm`
        gives them: the training data through the filters here, the fit in the child."""
        from pumpdiag_cli.experiments import pipeline

        try:
            arrays, evaluation = pipeline.train_svm(self.config, self.model_set, fit=self._fit_in_child)
            pipes.send(self._to_child, evaluation)
        except (EOFError, BrokenPipeError):
            self.job.wait()   # the child's own error
            raise PumpdiagError("training the SVM failed: its process ended") from None
        finally:
            os.close(self._from_child)
            os.close(self._to_child)
        return arrays, evaluation

    def _fit_in_child(self, training: Any, seed: int) -> Any:
        if self.while_fitting is not None:   # this process's part is done: a core for other work
            self.while_fitting()
        pipes.send(self._to_child, (training, seed))   # (blocks until the child, done importing, reads it)
        return pipes.receive(self._from_child)

    def save(self) -> None:
        self.job.go()

    def wait(self) -> None:
        self.job.wait()

    def cancel(self) -> None:
        self.job.cancel()
