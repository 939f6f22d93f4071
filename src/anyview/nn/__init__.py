"""Neural-network building blocks shared by anyview's policies."""
