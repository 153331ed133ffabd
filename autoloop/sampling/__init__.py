"""Training data for fine-tuning: sequences, loop pairs, frame graphs, clips, augmentation.

``TrainingSet.build(roots, loops_db, SamplingConfig())`` checks the data against the loop
database and prepares every sequence's frame graph; ``ts.sample(generator)`` draws a
:class:`Clip` (``clip.batch()`` feeds ``AutoLoopNet``; ``clip.loop_targets()`` the loss).

Modules: ``config`` (options, ``DataError``, DPVO's held-out list), ``sequences`` (finding
folders), ``frame_graph`` (induced-flow graph and its cache), ``walk`` (DPVO's clip walk and
loop clips), ``augment`` (DPVO's augmentation), ``clips`` (reading a clip into DPVO's
units), ``training_set`` (all of it together).
"""

from autoloop.sampling.clips import Clip, load_clip
from autoloop.sampling.config import DPVO_TEST_SEQUENCES, AugmentConfig, DataError, SamplingConfig
from autoloop.sampling.frame_graph import FrameGraph, load_frame_graph
from autoloop.sampling.training_set import TrainingSequence, TrainingSet

__all__ = ["AugmentConfig", "Clip", "DPVO_TEST_SEQUENCES", "DataError", "FrameGraph", "SamplingConfig",
           "TrainingSequence", "TrainingSet", "load_clip", "load_frame_graph"]
