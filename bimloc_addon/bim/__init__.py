"""BIM side of the engine: IFC loading by storey, element table, dominant directions, map sampling."""
