"""Diagnostics: why the model errs, what the tipping rule and the reaction do, damage."""
