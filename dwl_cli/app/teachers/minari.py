"""A Minari dataset directory (:mod:`dwl_cli.formats.minari`), imported."""

from dwl_cli.app.teachers.dataset import Dataset
from dwl_cli.formats import minari

TEACHER = Dataset(minari.NAME)
