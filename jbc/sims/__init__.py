"""The plant and its inputs: weather, solar geometry and PV."""
