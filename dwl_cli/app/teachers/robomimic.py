"""A robomimic HDF5 file (:mod:`dwl_cli.formats.robomimic`), imported; its filter keys name the sources."""

from dwl_cli.app.teachers.dataset import Dataset
from dwl_cli.formats import robomimic

TEACHER = Dataset(robomimic.NAME)
