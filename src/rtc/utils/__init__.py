"""Small helpers the rooms share: config dataclasses as CLI flags (``flags``), optional imports
(``imports``), progress bars, figures, device meshes (``sharding``) and work units (``workunits``)."""
