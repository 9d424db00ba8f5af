"""gtr's Hydra configs. Importing the package registers the config groups' schemas (``conf.schemas``)."""

from conf.schemas import register_schemas

register_schemas()
