"""The executed-success model: grasp features -> the probability that executing the grasp holds."""
