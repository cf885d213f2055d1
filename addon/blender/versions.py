"""What differs between the Blender versions the add-on supports (4.2 LTS to 5.3) and is met in
more than one place. Each difference is told by the API itself (an attribute present or not), not
by a version number."""

from __future__ import annotations


def node_tree(id_block):
    """The node tree of a material or world. From 5.0 a new one has its tree; before, the tree
    comes with ``use_nodes``, which 5.3 says goes away in 6.0: set it only where it is needed."""
    if id_block.node_tree is None:
        id_block.use_nodes = True
    return id_block.node_tree


def with_media_type(image_settings, media_type: str, settings: list) -> list:
    """(attribute, value) pairs to set in order on ``image_settings``: ``settings``, after
    ``media_type`` where this Blender has it (5.0 on, where it is chosen before the file format)."""
    first = [("media_type", media_type)] if hasattr(image_settings, "media_type") else []
    return first + list(settings)
