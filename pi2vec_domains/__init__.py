"""pi2vec domains: where datasets, policies and ground truth come from (between the core and storage).

``protocol`` (specs, the row layout, episodes, the optional simulator), ``policies`` (the
checkpoint loader, any domain's; ``checkpoint_archive`` opens a ``.pt2`` without running what it
carries, ``checkpoint_files`` recognises one), ``imported`` (offline data, validated; no
simulator), ``metaworld`` (envs, collection, scripted experts, zoos) and ``registry``, the only
module the layers above import a domain through.
"""
