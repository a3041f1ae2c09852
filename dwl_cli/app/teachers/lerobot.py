"""A LeRobot dataset directory (:mod:`dwl_cli.formats.lerobot`), imported; its ``source`` column names the sources."""

from dwl_cli.app.teachers.dataset import Dataset
from dwl_cli.formats import lerobot

TEACHER = Dataset(lerobot.NAME)
